# AdamW, its learning rate cosine-annealed to 0 over trainer.max_epochs (stepped once an epoch).
# Both are partials built in configure_optimizers (surgact.models.optim); the option that
# includes this file sets lr and weight_decay.
defaults:
  - adamw@_here_
  - _self_

scheduler:
  _target_: torch.optim.lr_scheduler.CosineAnnealingLR
  _partial_: true
  T_max: ${trainer.max_epochs}
