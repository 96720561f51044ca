# CI-sized Table III sweep: the recognized-gesture cells of ci_table2 (same folders).
#   python train.py -m --config-dir sweeps --config-name ci_table3
defaults:
  - ci_table2
  - _self_

hydra:
  sweeper:
    params:
      task.gestures: recognized
