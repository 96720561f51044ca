# Model selection on the validation trials' val/score (training users only; higher is better):
# the mean of accuracy, edit and F1@10 (the context models: over their five state variables).
# A training recipe (conf/training/) that selects on it includes this file.
model_checkpoint:
  monitor: val/score
  mode: max
early_stopping:
  monitor: val/score
  mode: max
