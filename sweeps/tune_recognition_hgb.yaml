# Hyper-parameter search of the per-frame HistGradientBoosting baseline (model=recognition_hgb)
# with the Optuna sweeper; objective val_acc (validation trials of the training users), as in
# tune_recognition.yaml.
#   python train.py -m --config-dir sweeps --config-name tune_recognition_hgb
defaults:
  - train
  - override model: recognition_hgb
  - override hydra/sweeper: optuna
  - override hydra/sweeper/sampler: tpe
  - _self_

objective: val_acc
figures: false

hydra:
  job:
    name: tune
  sweep:
    # the scheme of sweeps/folders.yaml (tree: hydra.job.name) with the study's start time: the
    # study is in memory, so a re-run starts a new one beside the old
    dir: multirun/${hydra.job.name}/${data.name}/${oc.select:data.surgical_task,tasks}/${fold_protocol}/${hydra.runtime.choices.model}/${features.name}/${now:%Y-%m-%d_%H-%M-%S}
    subdir: trial_${hydra.job.num}
  sweeper:
    direction: maximize
    study_name: tune_recognition_hgb
    n_trials: 30
    n_jobs: 1
    sampler:
      seed: ${seed}
      n_startup_trials: 10
    params:
      model.classifier.learning_rate: tag(log, interval(0.02, 0.3))
      model.classifier.max_leaf_nodes: choice(15, 31, 63, 127)
      model.classifier.min_samples_leaf: choice(20, 100, 400)
      model.classifier.l2_regularization: tag(log, interval(0.001, 10.0))
      model.frame_stride: choice(1, 3, 6)
