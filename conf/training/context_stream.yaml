# @package _global_
# How model=context_stream trains (its model option's defaults list selects this file):
# whole-trial crops, epochs and model selection.
# task.datamodule.augmentation: the training crops' augmentation, off (conf/augmentation/)
defaults:
  - /augmentation@task.datamodule.augmentation: default
  - _self_
trainer:
  max_epochs: 20
# model selection on the validation trials of the training users: mean of accuracy, macro-F1
# and edit (each the mean over the five state variables); the epoch with the best one is kept.
# (Why not the gesture model's "every trial, last epoch": docs/archive/2026-12-15_recognition_log.md.)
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
    # the last trial of each training user validates: trial|user|none (none: the last epoch)
    val: trial
    batch_size: 4
    onehot_context: true
