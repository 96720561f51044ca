# @package _global_
# How model=recognition_offline trains (its model option's defaults list selects this file):
# 30 epochs of every training trial, whole trials one a step, the last epoch kept
# (task.datamodule.val=none). Why these: docs/archive/2026-12-21_generalization.md (epochs) and
# docs/archive/2026-12-21_offline_recognition.md (the last epoch).
# task.datamodule.augmentation: the training crops' augmentation, speed perturbation
# (conf/augmentation/speed.yaml; task.datamodule.augmentation.speed=0 turns it off)
defaults:
  - /augmentation@task.datamodule.augmentation: speed
  - _self_
trainer:
  max_epochs: 30
# model selection, with validation trials (task.datamodule.val=trial|user)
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
    chunk: null  # whole training trials
    batch_size: 1  # one trial a step: no padding, which an acausal model would see
    # every training trial trains, the last epoch is kept: trial|user|none
    val: none
    onehot_context: true
