# Baseline of task=errors: scikit-learn HistGradientBoostingClassifier on summary statistics of
# each segment's frames (per feature: mean, std, min, max, first, last; the duration; the
# gesture one-hot). Not a LightningModule: the fold runner dispatches on `name`.
name: errors_hgb
classifier:
  _target_: sklearn.ensemble.HistGradientBoostingClassifier
  learning_rate: 0.05
  max_iter: 200
  max_leaf_nodes: 15
  min_samples_leaf: 10
  l2_regularization: 1.0
  early_stopping: false
  random_state: ${seed}
