# @package _global_
# How model=prediction trains: on every training trial (no validation split), keeping the last
# epoch, whose weights are an exponential moving average over the last ~200 optimizer steps
# (about an epoch; docs/archive/2026-12-15_prediction_log.md). task.datamodule.val=trial|user
# brings validation back.
callbacks:
  ema:
    _target_: lightning.pytorch.callbacks.EMAWeightAveraging
    decay: 0.995
task:
  datamodule:
    val: none
