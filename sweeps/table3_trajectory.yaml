# Table III of the paper: end-to-end trajectory prediction (RMSE / MAE / MAPE per coordinate),
# the 5 prediction rows with recognized observed gestures. These are the "recognized" cells of
# Table II (same folders): after table2_prediction this sweep only reuses finished cells.
#   python train.py -m --config-dir sweeps --config-name table3_trajectory
defaults:
  - table2_prediction
  - _self_

hydra:
  sweeper:
    params:
      task.gestures: recognized
