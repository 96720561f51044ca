# Gesture + trajectory prediction: from 1 s observed (10 steps at 10 Hz) to the next 1 s.
defaults:
  # task.context: how feature part ci infers the context (conf/inferred_context/)
  - /inferred_context@context: default
  - _self_

name: prediction
# Observed gestures fed to the model: gt (ground truth) | recognized (end to end: the
# recognition model of the same fold labels the test trials' observation windows; training and
# validation use ground truth unless training_gestures says otherwise).
gestures: gt
# Observed gestures of the training and validation pairs (the training users' trials; targets
# stay ground truth), end to end only: truth | recognized_in_sample (the fold's recognizer, which
# trained on those trials, labels them) | recognized_crossfit (the training users in
# crossfit_groups groups, sorted and dealt in turn; each group labeled by a recognizer of
# task.recognition's config trained on the other training users only, trained once and kept in
# <output_dir>/recognition/<recognizer folder>_crossfit<k>_<fold>/). Each trial labeled whole by
# the recognizer's offline labeling. See docs/archive/2026-12-25_prediction_e2e.md.
training_gestures: truth
crossfit_groups: 3
recognition:
  # Folder with fold_<user>/checkpoints/best.ckpt of recognition runs on the prediction group's
  # frame features (parts minus g). null: <output_dir>/recognition/<those parts>/folds; a missing
  # checkpoint is trained there first. Point it at a recognition run's folds/ to reuse it.
  dir: null
  # Config groups composed (by Hydra) into this run's config when it has to be trained (model:
  # recognition_offline, the real-time recognizer (with overrides below) | recognition, the
  # paper's window model; a checkpoint of another model than this one is refused). Another model than recognition trains into <parts>_<model>/.
  task: recognition
  model: recognition_offline
  # recognition_offline: end to end it needs a finite model.net.future (0: a label at most one
  # 0.2 s block late; an observation window's labels come from the frames up to its end only),
  # from `dir`'s runs or, when trained here, from `overrides` (the preflight refuses null).
  # Overrides (dotlist, model.* only, settings the model has) merged over the recognizer's
  # model: another model needs its own, e.g. task.recognition.model=recognition
  # task.recognition.overrides=[]; each list trains into its own folder
  # (<parts>_<model>_<a key of the list>).
  overrides: ["model.net.future=0"]
  # Trainer settings merged over the recognition run's last (e.g. {max_epochs: 3}); null: the
  # model option's training recipe (conf/training/), else this run's trainer.
  trainer: null
# Change gate: keep "the last observed gesture continues" for a window unless the model's
# probability that its future leaves that gesture exceeds this threshold (scored as gated_*,
# beside the ungated model): null (off) | a number in [0, 1] | auto (chosen per fold on the
# validation pairs' window accuracy, training users only).
change_gate: null
# Folder of a finished prediction run's folds (fold_<user>/checkpoints/best.ckpt + fold_<user>.json):
# score its chosen models instead of training (at training_gestures=truth the model trains on
# ground truth, so a gt run's models serve an end-to-end run); refused unless model, trainer,
# callbacks, datamodule, training_gestures, features, classes, seed, fold split and data match.
# null: train.
model_dir: null
datamodule:
  _target_: surgact.data.prediction_data.PredictionDataModule
  _partial_: true
  # 30 Hz -> 10 Hz: keep every 3rd labeled frame.
  downsample: 3
  obs: 10
  pred: 10
  # Training-pair stride in 10 Hz steps (evaluation pairs always use stride pred); with
  # batch_size, what one epoch costs.
  train_stride: 4
  batch_size: 32
  # Validation/test batch size (eval mode only: affects speed, not results).
  eval_batch_size: 256
  # Validation split from the training users: trial | user | none (model=prediction sets none).
  val: trial
  # Regression target: offset (from the last observed position) | absolute (position).
  trajectory_target: offset
  num_workers: 0
