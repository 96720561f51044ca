# @package _global_
# How model=errors trains (its model option's defaults list selects this file): epochs and
# model selection on the validation trials' loss (training users only).
trainer:
  max_epochs: 40
callbacks:
  early_stopping:
    patience: 10
