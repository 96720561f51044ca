# Weights & Biases, offline: its run files under <output_dir>/wandb/ (one run per fold, named
# fold_<U>, in the project surgact, grouped by <task>/<features>); nothing leaves the machine.
# Upload later with `wandb sync <output_dir>/wandb/offline-run-*`. Needs the `wandb` extra.
wandb:
  _target_: lightning.pytorch.loggers.WandbLogger
  project: surgact
  group: ${task.name}/${features.name}
  save_dir: ${output_dir}
  offline: true
