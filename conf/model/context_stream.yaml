# Streaming context recognizer: the streaming gesture recognizer's backbone (causal
# TCN over the trial's whole past + 1 s lookahead; lookahead=0: strictly causal) with one block of
# logits per COMPASS state variable, for task=context (and task.context.model of feature ci).
# Trains on long crops of whole trials with its own epochs and model selection
# (conf/training/context_stream.yaml). See src/surgact/models/context_stream.py and
# docs/archive/2026-12-15_recognition_log.md.
defaults:
  - /training@_global_: context_stream
  - _self_

_target_: surgact.models.context_stream.ContextStreamModule
_partial_: true  # in_dim, n_classes (per state variable) and the columns' roles: the data
_convert_: all
# the backbone (surgact.models.recognition_stream.StreamRecognizer), built with the data's
# sizes and column roles
net:
  _target_: surgact.models.recognition_stream.StreamRecognizer
  _partial_: true
  # tcn: causal dilated multi-stage TCN | gru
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
lr: 0.003
weight_decay: 0.0001
smooth_weight: 0.15
smooth_tau: 4.0
# cross-entropy class weights (count / mean count) ** -class_balance per variable (0: none)
class_balance: 0.5
relative_positions: false
