# Context recognizer on the bounded-future offline network
# (surgact.models.context_offline.OfflineContextModule): model=recognition_offline's network
# (surgact.models.recognition_offline.OfflineEnsemble) with one block of logits per COMPASS state
# variable (n_classes, their class counts, comes from the data), for task=context and the context
# recognizer of feature part ci. Its future is bounded (0: a frame's states at the end of its
# frame block), so the live context path streams it ahead of the gesture recognizer at no added
# lag. How it trains: conf/training/context_offline.yaml.
defaults:
  - shared/adamw_cosine@_here_
  - _self_

_target_: surgact.models.context_offline.OfflineContextModule
_partial_: true  # in_dim, n_classes and the columns' roles come from the data
_convert_: all
net:
  _target_: surgact.models.recognition_offline.OfflineEnsemble
  _partial_: true
  # the settings of model=recognition_offline's network (conf/model/recognition_offline.yaml)
  n_models: 1
  first_stage: tcn
  channels: 32
  n_layers: 10
  n_stages: 4
  kernel_size: 3
  gru_hidden: 64
  gru_layers: 2
  dropout: 0.5
  feature_dropout: 0.2
  frame_step: 6
  # the 30 Hz frames of future a state label may see beyond the end of its frame block:
  # 0 = none (the states of a frame known at most one block, 0.2 s, after it); null = the whole
  # trial (not real time: no live context path, no streaming)
  future: 0
  future_spread: even
optimizer:
  lr: 0.004
  weight_decay: 0.0001
smooth_weight: 0.15
smooth_tau: 4.0
# cross-entropy class weights (count / mean count) ** -class_balance per variable (0: none)
class_balance: 0.5
