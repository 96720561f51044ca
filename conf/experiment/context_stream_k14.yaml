# @package _global_
# Context recognition with the streaming recognizer on K14:
# `python train.py experiment=context_stream_k14` (= `task=context model=context_stream
# features=k14`).
defaults:
  - override /task: context
  - override /model: context_stream
  - override /features: k14
  - _self_
