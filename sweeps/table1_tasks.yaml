# Table I on every JIGSAWS task: the kinematic / context rows with data.surgical_task as a sweep axis
# (video features ship with the Suturing release only), next to the per-frame gradient-boosting
# baseline (model=recognition_hgb) on the same folds. One job = one (task, model, row), all folds
# of the protocol (fold_protocol=louo by default; append fold_protocol=loso for the 5 LOSO folds):
#   multirun/recognition/<data.name>/<data.surgical_task>/<fold_protocol>/<model>/<features>/seed_<seed>/
# (the tree of Table I: its Suturing / recognition cells are table1_recognition's, trained once)
# Fixed folders: re-running resumes. Real data: append data=jigsaws data.root=... (README.md).
#   python train.py -m --config-dir sweeps --config-name table1_tasks
defaults:
  - train
  - folders
  - _self_

hydra:
  job:
    name: recognition
  sweeper:
    params:
      data.surgical_task: Suturing,Needle_Passing,Knot_Tying
      model: recognition,recognition_hgb
      features: k38,k14,c,k14_c
