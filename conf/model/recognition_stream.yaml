# Streaming recognizer: a causal backbone over the trial's whole past, state carried
# between windows, plus a 1 s lookahead inside each tumbling window (lookahead=0: strictly causal).
# It trains on long chunks of whole trials with its own epochs and model selection
# (conf/training/recognition_stream.yaml). See src/surgact/models/recognition_stream.py and
# docs/archive/2026-12-15_recognition_log.md.
defaults:
  - /training@_global_: recognition_stream
  - _self_

_target_: surgact.models.recognition_stream.StreamRecognitionModule
_partial_: true  # in_dim, n_classes and the columns' roles come from the data
_convert_: all
# the backbone (surgact.models.recognition_stream.StreamEnsemble of StreamRecognizer members),
# built with the data's sizes and column roles
net:
  _target_: surgact.models.recognition_stream.StreamEnsemble
  _partial_: true
  # seed ensemble: members trained side by side (each its own loss), prediction = log of the
  # mean of their probabilities, streamed as one graph; N members: about N x the training CPU
  # and the per-push latency (1: the plain recognizer)
  n_models: 1
  # tcn: causal dilated multi-stage TCN (MS-TCN with causal convolutions) | gru
  backbone: tcn
  channels: 32
  n_layers: 10  # dilations 1..512: receptive field 2047 frames (68 s) per stage
  n_stages: 2
  kernel_size: 3
  gru_hidden: 128
  gru_layers: 1
  dropout: 0.2
  # frames of lookahead: the tumbling window (30 = 1 s, today's latency) | 0: label on arrival
  lookahead: 30
  refine_hidden: 64
lr: 0.003
weight_decay: 0.0001
smooth_weight: 0.15
smooth_tau: 4.0
# K14 tool positions relative to the trial's first frame (each set-up's offset removed)
relative_positions: false
# online segment decoding after the model (surgact.models.decoding), parameters chosen on the
# validation trials: none | hysteresis (min duration, 0 or k-1 frames of lag) | hmm (zero lag)
# | auto (the hysteresis and hmm candidates together)
# Default: hysteresis k = 30 with 29 frames of relabelling lag, fixed (decoder_params; the choice
# validation made, docs/archive/2026-12-15_recognition_log.md); with validation trials
# (task.datamodule.val=trial|user) decoder_params=null searches the grid.
decoder: hysteresis
decoder_params: {k: 30, lag: 29}
