# @package _global_
# Online error detection with the HGB detector (Table IV's boundary-jitter row; with
# model.trailing_window=30 on top, the best end-to-end row): at every 1 s
# window push, the classifier fit on jittered segment boundaries (as recognized gestures have):
# `python train.py experiment=errors_hgb_online` (= `task=errors model=errors_hgb
# model.online_window=30 model.boundary_jitter=30`); live beside a recognizer: --errors-run.
defaults:
  - override /task: errors
  - override /model: errors_hgb
  - _self_

model:
  online_window: 30
  boundary_jitter: 30
