# Transformer encoder (no TCN) + 2-layer / 4-head decoder, gesture and trajectory heads.
_target_: surgact.models.prediction.PredictionModule
_partial_: true  # in_dim, n_classes, windows and target scaling come from the data
d_model: 64
enc_layers: 2
enc_heads: 4
dec_layers: 2
dec_heads: 4
ff_dim: 128
dropout: 0.1
# Learned skip adding w * one_hot(last observed gesture) to the logits; initial w (0: off).
persistence_init: 2.0
# lambda: loss = CE + traj_weight * cumulative L2 (normalized targets, summed over the window)
traj_weight: 0.05
lr_factor: 1.0
warmup_steps: 400
weight_decay: 0.0
