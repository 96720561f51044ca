# @package _global_
# CI size: a tiny embedded dataset (3 users, 2 short trials each), 2 folds, 1 whole epoch (a
# shorter fit is refused: it would not be a result), no figures, few latency windows. Results
# land under multirun/ci/, never mixed with the full sweeps (the data hash differs anyway).
data:
  users: BCD
  trials_per_user: [2, 2]
  mean_duration_s: 12.0
fold: [B, C]
latency_windows: 5
figures: false
trainer:
  max_epochs: 1
  limit_val_batches: 2
  enable_progress_bar: false
