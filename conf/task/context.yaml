# Context recognition: the five COMPASS states of every frame of each 1 s window (30 frames),
# from frame features a live system has (features must not hold c, ci or g; e.g. features=k14).
name: context
datamodule:
  _target_: surgact.data.recognition_data.ContextDataModule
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
