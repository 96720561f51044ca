# @package _global_
# The streaming gesture recognizer on the kinematics K14: `python train.py experiment=stream_k14`
# (the same run as `model=recognition_stream features=k14`).
defaults:
  - override /model: recognition_stream
  - override /features: k14
  - _self_
