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
# Segment mode: where the decision threshold (highest F1) is chosen. users: on the out-of-fold
# predictions of one inner fold per training user (leave one training user out), the classifier
# then fit on all the training users' trials (validation trials included); val: on the
# validation trials of the training users, the classifier fit on the other training trials.
# users: chosen on validation users (F1 0.70 -> 0.75 pooled, AUC 0.835 -> 0.848;
# docs/archive/2026-12-24_errors.md, "2026-12-25 (segment features)"). Online (online_window):
# both thresholds are the validation trials' traces', whatever this says.
threshold_on: users
# Segment mode: the segment's P(erroneous) scored and thresholded is (1 - linear_weight) * the
# classifier's + linear_weight * a logistic regression's (StandardScaler then `linear`, fit on
# the same segments, out of fold as the classifier where the threshold is), the regression
# reading the summary, then linear_stats (quantiles: 10/25/50/75/90 %; thirds: the mean of each
# third of the segment), then the gesture one-hot. 0: the classifier alone (the default). 0.3
# with k38: chosen on validation users (pooled AUC 0.879 -> 0.887, F1 0.782 -> 0.810; with k14
# level; docs/archive/2026-12-24_errors.md, "2026-12-25 (segment features)"). Its statistics
# need the whole segment: the online mode (online_window) refuses a weight.
linear_weight: 0.0
linear_stats: [quantiles, thirds]
linear:
  _target_: sklearn.linear_model.LogisticRegression
  C: 0.01
  max_iter: 2000
# Online (null: off, each segment judged whole): the classifier applied causally to the gesture
# so far at every window push (the trial frames ending a window of this many frames, 30 = the
# stream's 1 s windows), the value held until the next push; a segment is scored with the value
# it holds at its last frame, and alarms as model=errors_online's (causal).
online_window: null
# With online_window: the alarm threshold is the lowest flagging at most this share of the
# normal gestures of the validation trials (training users only). 0.1 (errors_online: 0.2):
# chosen on validation users, where 0.2 flagged 32 % of the normal gestures.
max_false_alarms: 0.1
# Online only: fit the classifier on jitter_copies copies of each training segment, its first
# and last frame each moved by up to this many frames (uniform; the label its own, weight
# 1 / copies), so that it has seen segments that start and end elsewhere, as the gestures a
# real-time recognizer recognizes do (end to end). null: the transcript's segments as they are.
boundary_jitter: null
jitter_copies: 3
# Online only: at each push the classifier reads the summary of the last this many frames
# (whatever gesture they were recognized as: robust to a recognized boundary that is off),
# the frames since the current gesture began and its one-hot, instead of the summary of the
# gesture so far; fit on one row per (jittered) training segment at its last frame.
# null: the gesture so far (experiment=errors_hgb_online sets 30).
trailing_window: null
