# The paper's recognizer (Section III): TCN feature transform -> transformer encoder -> linear
# head per frame, trained with Adam and the Noam schedule.
defaults:
  - shared/noam@_here_
  - _self_

_target_: surgact.models.recognition.RecognitionModule
_partial_: true  # in_dim and n_classes come from the data
_convert_: all
# the network (surgact.models.recognition.GestureRecognizer), built with the data's sizes
net:
  _target_: surgact.models.recognition.GestureRecognizer
  _partial_: true
  d_model: 60
  n_layers: 3
  n_heads: 2
  ff_dim: 128
  dropout: 0.1
  tcn_channels: [64, 64]
  kernel_size: 5
  pool_kernel: 3
  pool_stride: 1
  # frame: a label per frame (the paper) | window: one label per window (the public code)
  scoring: frame
# Adam (betas 0.9 / 0.98, eps 1e-9; foreach: its parameter updates batched) at rate 1.0, scaled
# every step by the Noam schedule (conf/model/shared/noam.yaml)
optimizer:
  weight_decay: 0.0
scheduler:
  warmup_steps: 400
  lr_factor: 1.0
