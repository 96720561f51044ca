# @package _global_
# A quick end-to-end check (seconds of CPU; README.md, "Smoke test"): one fold of a small
# synthetic data set, one epoch, every output written as a full run writes it. `python train.py experiment=smoke`
# (any other override still applies, e.g. `experiment=smoke features=k14`).
defaults:
  - override /data: synthetic

data:
  users: BCDE
  trials_per_user: [2, 2]
  mean_duration_s: 20.0
fold: B
latency_windows: 20
trainer:
  max_epochs: 1
