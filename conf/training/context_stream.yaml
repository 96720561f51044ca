# @package _global_
# How model=context_stream trains: as model=recognition_stream (whole-trial crops, the data
# module, model selection on val/score, here the mean over the five state variables), with 20
# epochs and the last trial of each training user validating: the epoch with the best val/score
# is kept.
defaults:
  - recognition_stream
  - _self_
trainer:
  max_epochs: 20
task:
  datamodule:
    # whole trials labeled with the five COMPASS states
    _target_: surgact.data.sequences.ContextSequenceDataModule
    val: trial
