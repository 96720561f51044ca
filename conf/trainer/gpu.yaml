# One GPU: `trainer=gpu`, mixed precision with `trainer.precision=16-mixed` (or bf16-mixed).
# Refused in one line before anything runs on a machine where torch sees no CUDA device.
# `trainer.accelerator=auto` (with the default trainer) takes a GPU when there is one, else the CPU.
defaults:
  - default
  - _self_

accelerator: gpu
devices: 1
# 32-true | 16-mixed | bf16-mixed
precision: 32-true
# Lightning's deterministic mode raises on CUDA ops without a deterministic kernel; warn instead.
# GPU results are repeatable only up to such kernels (the CPU default is bit-exact).
deterministic: warn
