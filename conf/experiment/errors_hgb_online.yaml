# @package _global_
# Online error detection with the HGB detector (Table IV's best end-to-end row): at every 1 s
# window push, the classifier reads the last 30 frames (whatever gesture they were recognized
# as), the frames since the recognized gesture began and its one-hot; fit on jittered segment
# boundaries (as recognized gestures have):
# `python train.py experiment=errors_hgb_online` (= `task=errors model=errors_hgb
# model.online_window=30 model.boundary_jitter=30 model.trailing_window=30`); live beside a
# recognizer: --errors-run. Chosen on validation users (docs/archive/2026-12-24_errors.md,
# "2026-12-25 (trailing window)").
defaults:
  - override /task: errors
  - override /model: errors_hgb
  - _self_

model:
  online_window: 30
  boundary_jitter: 30
  trailing_window: 30
