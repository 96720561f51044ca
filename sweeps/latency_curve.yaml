# The latency-accuracy curve of the bounded-future recognizer: model=recognition_offline at its
# recipe with model.net.future = 0, 6, 15, 30, 60, 150 frames (0, 0.2, 0.5, 1, 2, 5 s of future
# beyond the label's 0.2 s block) and null (the whole trial), K14 and K14+C, the online
# hysteresis decoder scored beside the raw labels (k = 30, 967 ms more). One job = one
# (features, future), all 8 LOUO folds, into
#   multirun/latency_curve/<data.name>/<data.surgical_task>/<fold_protocol>/recognition_offline/<features>/future_<future>/seed_<seed>/
#   python train.py -m --config-dir sweeps --config-name latency_curve
defaults:
  - train
  - folders
  - override model: recognition_offline
  - _self_

model:
  decoder: hysteresis
  decoder_params: {k: 30, lag: 29}
fold_workers: 2
figures: false

hydra:
  job:
    name: latency_curve
  sweep:
    subdir: ${features.name}/future_${model.net.future}/seed_${seed}
  sweeper:
    params:
      features: k14,k14_c
      model.net.future: 0,6,15,30,60,150,null
