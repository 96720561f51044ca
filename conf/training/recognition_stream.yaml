# @package _global_
# How model=recognition_stream trains (its model option's defaults list selects this file):
# whole-trial crops, epochs and model selection.
# 30 epochs of two 60 s crops per training trial, the last epoch kept: trained on every trial of
# the training users (task.datamodule.val=none below). Why these:
# docs/archive/2026-12-15_recognition_log.md.
# task.datamodule.augmentation: the training crops' augmentation, off (conf/augmentation/)
defaults:
  - /augmentation@task.datamodule.augmentation: default
  - _self_
trainer:
  max_epochs: 30
# model selection, with validation trials (val=trial|user): accuracy, edit and F1@10 together
callbacks:
  model_checkpoint:
    monitor: val/score
    mode: max
  early_stopping:
    monitor: val/score
    mode: max
task:
  datamodule:
    _target_: surgact.data.sequences.SequenceDataModule
    # training crops of this many frames (null: whole trials), drawn afresh every epoch
    chunk: 1800
    chunks_per_trial: 2
    # every training trial trains (no validation split; the last epoch is kept): trial|user|none
    val: none
    batch_size: 4
    onehot_context: true
