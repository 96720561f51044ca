# What model=recognition_stream and model=context_stream share: the causal backbone
# (surgact.models.stream_network.StreamRecognizer, built with the data's sizes and column
# roles) and how its loss and optimizer are set. Each option includes this file and adds its own.
defaults:
  - adamw_cosine@_here_
  - _self_

_partial_: true  # in_dim, n_classes and the columns' roles come from the data
_convert_: all
net:
  _target_: surgact.models.stream_network.StreamRecognizer
  _partial_: true
  # tcn: causal dilated multi-stage TCN (MS-TCN with causal convolutions) | gru
  backbone: tcn
  channels: 32
  n_layers: 10  # dilations 1..512: receptive field 2047 frames (68 s) per stage
  n_stages: 2
  kernel_size: 3
  gru_hidden: 128
  gru_layers: 1
  dropout: 0.2
  # frames of lookahead: the tumbling window (30 = 1 s) | 0: a label per frame on arrival
  lookahead: 30
  refine_hidden: 64
# AdamW, its learning rate cosine-annealed over trainer.max_epochs (shared/adamw_cosine.yaml)
optimizer:
  lr: 0.003
  weight_decay: 0.0001
# weight and clip of the smoothing loss (truncated MSE of neighbouring frames' log-probabilities)
smooth_weight: 0.15
smooth_tau: 4.0
# K14 tool positions relative to the trial's first frame (each set-up's offset removed)
relative_positions: false
