# Table II / III rows with the inferred context (ci) in place of the annotated C, next to their
# oracle rows (sweeps/table2_prediction.yaml), x the observed-gesture source. One job = one
# (row, source), all 8 LOUO folds, into the same tree as Table II:
#   multirun/prediction/<data.name>/<data.surgical_task>/<fold_protocol>/prediction/<features>/<gestures>/seed_<seed>/
#   python train.py -m --config-dir sweeps --config-name table2_inferred_context
defaults:
  - train
  - folders
  - override task: prediction
  - _self_

hydra:
  job:
    name: prediction
  sweep:
    subdir: ${features.name}/${task.gestures}/seed_${seed}
  sweeper:
    params:
      features: k14_g_ci,k14_g_vspatial_ci
      task.gestures: gt,recognized
