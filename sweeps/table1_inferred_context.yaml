# Table I rows with the inferred context (ci) in place of the annotated C: the rows the report
# puts right after their oracle rows (sweeps/table1_recognition.yaml), with the share of the
# oracle gain kept. One job = one row, all 8 LOUO folds, into the same tree as Table I:
#   multirun/recognition/<data.name>/<data.surgical_task>/<fold_protocol>/recognition/<features>/seed_<seed>/
# Each fold trains its context recognizer and the out-of-fold ones (inner folds over the training
# users; task.context.inner_folds=3 for fewer) under <row>/seed_<seed>/context/.
#   python train.py -m --config-dir sweeps --config-name table1_inferred_context
defaults:
  - train
  - folders
  - _self_

hydra:
  job:
    name: recognition
  sweeper:
    params:
      features: ci,k14_ci,k14_ci_vspatial,k14_vseg_ci
