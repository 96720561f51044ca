# CI-sized Table I sweep: 2 rows x 2 folds on a tiny embedded dataset, 1 short epoch.
#   python train.py -m --config-dir sweeps --config-name ci_table1
defaults:
  - table1_recognition
  - ci: tiny
  - _self_

hydra:
  job:
    name: ci/recognition
  sweeper:
    params:
      features: k14,k14_c
