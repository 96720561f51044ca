# @package _global_
# Offline recognizer: an acausal multi-stage TCN over whole trials (MS-TCN++ manner), NOT real
# time: every label sees the whole trial, past and future. Its rows are marked
# "offline (not real time)"; it has no streaming graph (export / stream refuse it).
# See src/surgact/models/recognition_offline.py and docs/archive/2026-12-21_offline_recognition.md.
model:
  _target_: surgact.models.recognition_offline.OfflineRecognitionModule
  _partial_: true
  _convert_: all
  # tcn: non-causal dilated residual convolutions | bigru: a bidirectional GRU prediction stage
  first_stage: tcn
  channels: 32  # 64: about 2.3x the CPU per epoch (research log)
  n_layers: 10  # dilations 1..512 per stage
  n_stages: 4  # the prediction stage + 3 refinement stages over its softmax
  kernel_size: 3
  gru_hidden: 64
  gru_layers: 2
  dropout: 0.5
  # dropout of whole input feature channels (after standardization on the training users)
  feature_dropout: 0.2
  # stages run at 30 / frame_step Hz (each block of frames averaged; labels repeated back):
  # 6 = 5 Hz, the receptive field of a stage 2047 blocks = 6.8 min, the whole of any trial
  frame_step: 6
  # seed ensemble: members trained side by side, prediction = mean of their probabilities
  n_models: 1
  lr: 0.001
  weight_decay: 0.0001
  smooth_weight: 0.15
  smooth_tau: 4.0
  aug_noise: 0.0
  aug_scale: 0.0
# 10 epochs of every training trial, the last epoch kept (task.datamodule.val=none below): on
# unseen validation users the last epochs were as good as the best (the research log)
trainer:
  max_epochs: 10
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
