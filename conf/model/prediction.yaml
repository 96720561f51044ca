# Transformer encoder (no TCN) + 2-layer / 4-head decoder, gesture and trajectory heads.
# How it trains (every training trial, weight averaging): conf/training/prediction.yaml.
defaults:
  - shared/noam@_here_
  - _self_

_target_: surgact.models.prediction.PredictionModule
_partial_: true  # in_dim, n_classes, windows and target scaling come from the data
_convert_: all
# the network (surgact.models.prediction.GesturePredictor), built with the data's sizes
net:
  _target_: surgact.models.prediction.GesturePredictor
  _partial_: true
  d_model: 64
  enc_layers: 2
  enc_heads: 4
  dec_layers: 2
  dec_heads: 4
  ff_dim: 128
  dropout: 0.1
  # Learned skip adding w * one_hot(last observed gesture) to the logits; initial w (0: off).
  persistence_init: 2.0
  # Gesture history beyond the 1 s window, from the observed gestures of the trial so far:
  # [] | any of elapsed (time in the current gesture), past (the gestures before it), pace
  # (the mean length of the trial's completed gestures, and the current one's time over it).
  history: []
  # How many past gestures `past` uses (at most 4, what the data carries).
  past_segments: 4
  # steps: classes per future step | transition: when the gesture changes (or not) and to what.
  gesture_head: steps
  # transition head: initial logit of "no change in the horizon" (the easy default).
  no_change_init: 3.0
# lambda: loss = CE + traj_weight * cumulative L2 (normalized targets, summed over the window)
traj_weight: 0.05
# Adam (betas 0.9 / 0.98, eps 1e-9; foreach: its parameter updates batched) at rate 1.0, scaled
# every step by the Noam schedule (conf/model/shared/noam.yaml)
optimizer:
  weight_decay: 0.0
scheduler:
  warmup_steps: 400
  lr_factor: 1.0
