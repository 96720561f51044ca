# @package _global_
# How model=errors_online trains: crops of trials (task.datamodule.chunk), epochs and model
# selection on the validation trials' loss (training users only).
trainer:
  max_epochs: 30
callbacks:
  early_stopping:
    patience: 8
