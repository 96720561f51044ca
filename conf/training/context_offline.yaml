# @package _global_
# How model=context_offline trains: as model=recognition_offline (30 epochs of every training
# trial, whole trials one a step, speed perturbation; conf/training/recognition_offline.yaml):
# every training trial trains (task.datamodule.val=none) and the last epoch is kept. With
# validation trials (task.datamodule.val=trial|user) the epoch with the best val/score (the mean
# over the five state variables of accuracy, macro-F1 and edit) is kept.
defaults:
  - recognition_offline
  - _self_
task:
  datamodule:
    # whole trials labelled with the five COMPASS states
    _target_: surgact.data.sequences.ContextSequenceDataModule
