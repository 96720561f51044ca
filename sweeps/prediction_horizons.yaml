# How prediction degrades with the horizon: 0.5 s, 1 s and 2 s ahead (task.datamodule.pred at
# 10 Hz: 5, 10, 20 steps; daVinciNet reports 0.5 s and 2 s), K14+G and K14+G+C, ground-truth and
# recognized observed gestures. One job = one (row, source, horizon), all 8 LOUO folds, into
#   multirun/prediction_horizons/<data.name>/<data.surgical_task>/<fold_protocol>/prediction/<features>/<gestures>/pred_<steps>/seed_<seed>/
# `surgact report` names the rows "<features> (<gestures> 0.5 s)" etc. (1 s rows as in Table II)
# and keeps the 0.5 s / 2 s rows out of the paper's tables (the paper predicts 1 s).
#   python train.py -m --config-dir sweeps --config-name prediction_horizons
defaults:
  - train
  - folders
  - override task: prediction
  - _self_

hydra:
  job:
    name: prediction_horizons
  sweep:
    subdir: ${features.name}/${task.gestures}/pred_${task.datamodule.pred}/seed_${seed}
  sweeper:
    params:
      features: k14_g,k14_g_c
      task.gestures: gt,recognized
      task.datamodule.pred: 5,10,20
