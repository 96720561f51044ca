# AdamW at a fixed rate, built over the module's parameters in configure_optimizers (a partial:
# surgact.models.optim). The option that includes this file sets lr and weight_decay.
optimizer:
  _target_: torch.optim.AdamW
  _partial_: true
scheduler: null
