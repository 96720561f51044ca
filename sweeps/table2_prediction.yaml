# Table II of the paper: gesture prediction, 5 feature-group rows x the observed-gesture source
# (gt: ground truth; recognized: end to end, the same fold's recognition model labels the test
# observation windows). One job = one (row, source); each job runs all 8 LOUO folds into
#   multirun/prediction/<data.name>/<data.surgical_task>/<fold_protocol>/prediction/<features>/<gestures>/seed_<seed>/
# Table III (trajectories, recognized gestures) reads the same folders: running both sweeps
# trains every cell once.
#   python train.py -m --config-dir sweeps --config-name table2_prediction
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
      features: k14_g,k14_g_c,k14_g_vspatial,k14_g_vspatial_c,k14_g_vseg
      task.gestures: gt,recognized
