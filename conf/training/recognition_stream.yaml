# @package _global_
# How model=recognition_stream trains: 30 epochs of two 60 s crops per training trial, drawn
# afresh every epoch; every trial of the training users trains (task.datamodule.val=none) and the
# last epoch is kept. With validation trials (task.datamodule.val=trial|user) the epoch with the
# best val/score (accuracy, edit and F1@10 together) is kept.
# task.datamodule.augmentation: the training crops' augmentation, off (conf/augmentation/)
defaults:
  - /augmentation@task.datamodule.augmentation: default
  - /callbacks/monitor@callbacks: val_score
  - _self_
trainer:
  max_epochs: 30
task:
  datamodule:
    _target_: surgact.data.sequences.SequenceDataModule
    # training crops of this many frames (null: whole trials)
    chunk: 1800
    chunks_per_trial: 2
    # validation split from the training users: trial | user | none (the last epoch is kept)
    val: none
    batch_size: 4
    onehot_context: true
