# Feature part ci (inferred context): the fold's context recognizer labels the test trials, and
# out-of-fold recognizers (inner folds over the training users) label the training users' trials.
# Folder of fold_<user>/checkpoints/best.ckpt (+ fold_<user>/inner_<users>/...). null:
# <output_dir>/context/<features>/folds; missing checkpoints are trained there first.
dir: null
# The recognizer's input parts. null: the group's kinematic and video parts (k14 if none).
features: null
# Inner folds over the training users: null = one per training user, or a number of groups.
inner_folds: null
# Config groups composed (by Hydra) into this run's config when a recognizer has to be trained
# (model: context_offline = the bounded-future offline network, future 0: a frame's states at
# the end of its 0.2 s frame block, whose training recipe conf/training/ sets its epochs,
# checkpoint monitor and data module | context = the 1 s window model, trained with this run's
# trainer).
task: context
model: context_offline
# Settings of the context config applied last (dotlist), e.g. '["trainer.max_epochs=30"]'.
overrides: []
