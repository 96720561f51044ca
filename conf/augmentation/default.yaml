# Augmentation of the whole-trial training crops (surgact.data.augmentation), the node
# task.datamodule.augmentation of the sequence models' training recipes (conf/training/).
# Every setting 0 = off (the default): the crops are those of the standardized trials.
# Validation and test trials are never augmented.
_target_: surgact.data.augmentation.CropAugmentation
# one rigid workspace rotation per crop, up to this many degrees about a random axis: both
# tools' k14 positions (about their mean over the crop) and linear velocities (raw units)
rotation_deg: 0.0
# the crop resampled in time by a factor in [1/(1+speed), 1+speed] (k14 velocities scaled)
speed: 0.0
# each arm's k14 positions (about its mean over the crop) and velocities scaled by 1 ± arm_scale
arm_scale: 0.0
# Gaussian noise of this many standard deviations on the standardized numeric columns
noise: 0.0
# the probability that a crop's two hands are swapped and the workspace mirrored (x = 0) in
# every kinematic part (k14, k38, k76; the JIGSAWS column map's hand_inversion)
hand_inversion: 0.0
