# Offline recognizer: an acausal multi-stage TCN over whole trials (MS-TCN++ manner), NOT real
# time: every label sees the whole trial, past and future. Its rows are marked
# "offline (not real time)"; it has no streaming graph (export / stream refuse it). With a
# finite net.future it is real time: stream, predict, export and bench latency take it.
# It trains on whole trials, one a step, every training trial, the last epoch kept
# (conf/training/recognition_offline.yaml). See src/surgact/models/recognition_offline.py and
# docs/archive/2026-12-21_offline_recognition.md.
defaults:
  - shared/adamw_cosine@_here_
  - _self_

_target_: surgact.models.recognition_offline.OfflineRecognitionModule
_partial_: true  # in_dim, n_classes and the columns' roles come from the data
_convert_: all
# the network (surgact.models.recognition_offline.OfflineEnsemble), built with the data's sizes
net:
  _target_: surgact.models.recognition_offline.OfflineEnsemble
  _partial_: true
  # seed ensemble: members trained side by side, prediction = mean of their probabilities
  n_models: 1
  # tcn: non-causal dilated residual convolutions | bigru: a bidirectional GRU prediction stage
  first_stage: tcn
  channels: 32  # width of every stage (the CPU per epoch grows with it)
  n_layers: 10  # dilations 1..512 per stage
  n_stages: 4  # the prediction stage + 3 refinement stages over its softmax
  kernel_size: 3  # odd: a centred kernel
  gru_hidden: 64
  gru_layers: 2
  dropout: 0.5
  # dropout of whole input feature channels (after standardization on the training users); 0.1
  # with future=30 is a recorded row (docs/RESULTS.md), not the default: at future=0 it
  # lowered edit on validation users (docs/archive/2026-12-24_realtime.md)
  feature_dropout: 0.2
  # stages run at 30 / frame_step Hz (each block of frames averaged; labels repeated back):
  # 6 = 5 Hz, the receptive field of a stage 2047 blocks = 6.8 min, the whole of any trial
  frame_step: 6
  # the 30 Hz frames of future a label may see beyond the end of its frame block: null = the
  # whole trial (offline, not real time); 0 = none (a label at most one block, 0.2 s, late);
  # 30 = 1 s. A finite budget (future // frame_step model frames) is spread over the layers:
  # centred kernels in the first layers of a stage until its share is spent, causal after
  future: null
  # how the budget is shared among the stages: even | first (all in the prediction stage)
  future_spread: even
# AdamW (conf/model/shared/adamw_cosine.yaml): its initial learning rate, cosine-annealed to 0
# over trainer.max_epochs (the recipe's 30, conf/training/recognition_offline.yaml, with which
# this rate was chosen: docs/archive/2026-12-21_generalization.md)
optimizer:
  lr: 0.004
  weight_decay: 0.0001
smooth_weight: 0.15
smooth_tau: 4.0
# online segment decoding of the labels (surgact.models.decoding): none (raw labels) | hysteresis | hmm | auto; a bounded-future run may take e.g.
# model.decoder=hysteresis 'model.decoder_params={k: 30, lag: 29}' (967 ms more lag)
decoder: none
decoder_params: null
# distillation from the fold's offline teacher (surgact.experiment.tasks.teacher): teacher null
# = off; a list of overrides (dotlist, e.g. [] or [model.net.future=30,model.net.n_models=3])
# of the recognition_offline recipe of this run's data and features (by default the whole trial,
# model.net.future=null), trained once per fold on that fold's training users (its last epoch
# kept) and cached in `dir` under its config key; its
# per-frame probabilities at `temperature` supervise every stage (KL x T^2, times `weight`)
# beside the cross-entropy and smoothing
distill:
  teacher: null
  weight: 1.0
  temperature: 2.0
  dir: outputs/teachers
