# Model selection on the validation split (training users only): never the test user.
model_checkpoint:
  _target_: lightning.pytorch.callbacks.ModelCheckpoint
  monitor: val/loss
  mode: min
  save_top_k: 1
  filename: best
# Ends a fold's training after `patience` epochs without a better val/loss (of trainer.max_epochs,
# 20 by default); the epoch kept is the best one either way (model_checkpoint above).
early_stopping:
  _target_: lightning.pytorch.callbacks.EarlyStopping
  monitor: val/loss
  mode: min
  patience: 5
