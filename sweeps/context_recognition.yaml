# Context recognition (no oracle): the five COMPASS states from the frame features a live system
# has, per LOUO fold. One job = one feature group; each runs all 8 folds into
#   multirun/context/<data.name>/<data.surgical_task>/<fold_protocol>/<model>/<features>/seed_<seed>/
# Its folds/fold_<U>/checkpoints are the fold models that label the test trials of the ci rows
# (pass task.context.dir=<that folder>/folds to reuse them there, e.g.
# multirun/context/synthetic/Suturing/louo/context_offline/k14/seed_0/folds; the ci rows' default
# recognizer is model=context_offline: give it here too, or task.context.model=context).
#   python train.py -m --config-dir sweeps --config-name context_recognition
defaults:
  - train
  - folders
  - override task: context
  - _self_

hydra:
  job:
    name: context
  sweeper:
    params:
      features: k14,k14_vspatial
