# Hyper-parameter search of the recognition model (model=recognition) with the Optuna sweeper
# (hydra-optuna-sweeper, extra `tune`). The objective is the fold mean of val_acc: frame
# accuracy of each fold's chosen checkpoint on its validation trials (training users only);
# the test users' scores are recorded but never optimized (a test metric is refused).
#   python train.py -m --config-dir sweeps --config-name tune_recognition
#   ... fold=B                  # tune for one test fold only (see sweeps/README.md)
#   ... hydra.sweeper.n_trials=50 objective=val_edit
# Results: multirun/tune/<data>/<data.surgical_task>/<fold_protocol>/recognition/<features>/<time>/, best trial in
# optimization_results.yaml there.
defaults:
  - train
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
    study_name: tune_recognition
    n_trials: 30
    n_jobs: 1
    sampler:
      seed: ${seed}
      n_startup_trials: 10
    params:
      model.net.d_model: choice(32, 60, 96)
      model.net.n_layers: range(1, 4)
      model.net.ff_dim: choice(64, 128, 256)
      model.net.dropout: interval(0.0, 0.4)
      model.scheduler.lr_factor: tag(log, interval(0.25, 4.0))
      model.scheduler.warmup_steps: choice(100, 400, 1000)
      model.optimizer.weight_decay: choice(0.0, 0.0001, 0.001)
      task.datamodule.train_stride: choice(10, 15, 30)
