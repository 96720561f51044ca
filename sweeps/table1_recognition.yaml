# Table I of the paper: gesture recognition, the 14 feature-group rows of the ablation.
# One job = one row; each job runs all 8 LOUO folds (fold=all) into
#   multirun/recognition/<data.name>/<data.surgical_task>/<fold_protocol>/recognition/<features>/seed_<seed>/
# A fixed folder, so re-running the same command resumes: finished (row, fold) cells are reused.
#   python train.py -m --config-dir sweeps --config-name table1_recognition
# Multi-seed: append seed=0,1,2. Real data: append data=jigsaws data.root=... (see README.md).
defaults:
  - train
  - folders
  - _self_

hydra:
  job:
    name: recognition
  sweeper:
    params:
      features: k38,k14,c,vspatial,vres,vseg,k14_c,k14_vspatial,k14_vres,k14_vseg,c_vspatial,k14_c_vspatial,k14_vseg_c,k14_vseg_c_vspatial
