# CI-sized Table II (and III) sweep: 1 row x {gt, recognized} x 2 folds, tiny data, 1 short epoch.
#   python train.py -m --config-dir sweeps --config-name ci_table2
defaults:
  - table2_prediction
  - ci: tiny
  - _self_

hydra:
  job:
    name: ci/prediction
  sweeper:
    params:
      features: k14_g_c
