# @package _global_
# How model=errors trains: epochs and model selection on the validation trials' loss (training
# users only).
trainer:
  max_epochs: 40
callbacks:
  early_stopping:
    patience: 10
