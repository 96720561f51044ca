# @package _global_
# How model=recognition_offline trains: 30 epochs of every training trial, whole trials one a
# step (no padding, which an acausal model would see); every training trial trains
# (task.datamodule.val=none) and the last epoch is kept. With validation trials
# (task.datamodule.val=trial|user) the epoch with the best val/score is kept.
# task.datamodule.augmentation: speed perturbation (conf/augmentation/speed.yaml;
# task.datamodule.augmentation.speed=0 turns it off)
defaults:
  - /augmentation@task.datamodule.augmentation: speed
  - /callbacks/monitor@callbacks: val_score
  - _self_
trainer:
  max_epochs: 30
task:
  datamodule:
    _target_: surgact.data.sequences.SequenceDataModule
    chunk: null  # whole training trials
    batch_size: 1
    # validation split from the training users: trial | user | none (the last epoch is kept)
    val: none
    onehot_context: true
