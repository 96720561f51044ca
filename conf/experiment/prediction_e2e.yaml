# @package _global_
# End-to-end prediction (paper Table II): the fold's own recognizer labels the observed gestures
# of the test trials: `python train.py experiment=prediction_e2e`
# (= `task=prediction features=k14_g task.gestures=recognized`).
defaults:
  - override /task: prediction
  - override /features: k14_g
  - _self_

task:
  gestures: recognized
