# Online mode of task=errors: a causal GRU over the trial's frames (features, the current
# gesture, the time since it began) gives P(current gesture erroneous) at every frame, from the
# frames so far only. surgact.models.error_detection.OnlineErrorModule.
defaults:
  - shared/adamw@_here_
  - _self_

_target_: surgact.models.error_detection.OnlineErrorModule
_partial_: true
_convert_: all
# the network (surgact.models.error_detection.OnlineErrorNet), built with the data's sizes
net:
  _target_: surgact.models.error_detection.OnlineErrorNet
  _partial_: true
  hidden: 64
  layers: 1
  dropout: 0.2
# AdamW at a fixed rate (conf/model/shared/adamw.yaml)
optimizer:
  lr: 2.0e-3
  weight_decay: 1.0e-3
# The alarm threshold: the lowest one flagging at most this share of the normal gestures of the
# validation trials (training users only).
max_false_alarms: 0.2
