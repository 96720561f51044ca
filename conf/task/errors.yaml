# Executional-error detection: each labelled gesture segment (transcript boundaries) normal or
# erroneous (labels: data.errors_root, or the synthetic data's own). model=errors: segment mode
# (the whole segment); model=errors_online: online mode (P(current gesture erroneous) at every
# frame); baselines model=errors_prior (each gesture's error rate) and model=errors_hgb
# (gradient boosting on summary statistics of each segment). Same folds, features and scaler
# as the other tasks; thresholds are chosen on the training users' validation trials.
name: errors
datamodule:
  _target_: surgact.data.error_segments.ErrorDataModule
  _partial_: true
  # segment mode: every segment resampled to this many steps
  length: 48
  batch_size: 32
  # Validation/test batch size (eval mode only: affects speed, not results).
  eval_batch_size: 256
  # Validation split from the training users (epoch choice, thresholds): trial | user | none
  # (none: the last epoch; thresholds chosen on the training trials).
  val: trial
  num_workers: 0
  # online mode: training crops of this many frames (null: whole trials)
  chunk: 900
