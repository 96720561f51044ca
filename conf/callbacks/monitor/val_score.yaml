# Model selection on the validation trials' val/score (training users only; higher is better),
# the score the module logs: the gesture models' mean of accuracy, edit and F1@10; the context
# model's mean of accuracy, macro-F1 and edit over the five state variables.
# A training recipe (conf/training/) that selects on it includes this file.
model_checkpoint:
  monitor: val/score
  mode: max
early_stopping:
  monitor: val/score
  mode: max
