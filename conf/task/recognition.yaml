# Gesture recognition: a label for every frame of each 1 s window (30 frames at 30 Hz).
defaults:
  # task.context: how feature part ci infers the context (conf/inferred_context/)
  - /inferred_context@context: default
  - _self_

name: recognition
datamodule:
  _target_: surgact.data.recognition_data.RecognitionDataModule
  _partial_: true
  window: 30
  # Training-window stride in frames: 30 = tumbling, smaller = overlapping (strided) windows.
  train_stride: 30
  batch_size: 10
  # Validation/test batch size (eval mode only: affects speed, not results).
  eval_batch_size: 256
  # Validation split from the training users: trial (last trial of each) | user | none.
  val: trial
  num_workers: 0
