# Segment mode of task=errors: a shared 1-D convolutional trunk over the resampled segment,
# one "erroneous" head per gesture and, where the labels have modes, one head per gesture and
# mode (an auxiliary loss). surgact.models.error_detection.SegmentErrorModule.
defaults:
  - shared/adamw@_here_
  # the HGB baseline's settings (conf/model/errors_hgb.yaml) under model.blend (the blend reads
  # its classifier; online_window, max_false_alarms, threshold_on and linear_* are not read here)
  - errors_hgb@blend
  - _self_
_target_: surgact.models.error_detection.SegmentErrorModule
_partial_: true  # in_dim, gestures, modes and the training error rate come from the data
_convert_: all
# the network (surgact.models.error_detection.SegmentErrorNet), built with the data's sizes
net:
  _target_: surgact.models.error_detection.SegmentErrorNet
  _partial_: true
  channels: 64
  kernel_size: 5
  n_layers: 3
  hidden: 64
  dropout: 0.3
# AdamW at a fixed rate (conf/model/shared/adamw.yaml)
optimizer:
  lr: 1.0e-3
  weight_decay: 1.0e-3
# weight of the per-mode heads' loss (0: no mode heads trained)
mode_weight: 0.3
# The segment's P(erroneous) scored and thresholded: (1 - blend.weight) * the network's +
# blend.weight * the errors_hgb baseline's (fit on the same training trials, its settings below;
# 0: the network alone). The fold runner does the blend; the module never sees this block.
blend:
  weight: 0.5
