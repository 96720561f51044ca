# Adam at rate 1.0 scaled every step by the Noam schedule (surgact.models.optim.NoamSchedule:
# warm-up over warmup_steps, then inverse-square-root decay, times lr_factor / sqrt(d_model)).
# Both are partials built in configure_optimizers; the option that includes this file sets
# optimizer.weight_decay and scheduler.warmup_steps / lr_factor.
optimizer:
  _target_: torch.optim.Adam
  _partial_: true
  lr: 1.0
  betas: [0.9, 0.98]
  eps: 1.0e-9
  foreach: true
scheduler:
  _target_: surgact.models.optim.NoamSchedule
  _partial_: true
  d_model: ${..net.d_model}
