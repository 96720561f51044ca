# The embedded default dataset: deterministic JIGSAWS-like Suturing trials (no download).
name: synthetic
# Gesture ids of the task's classes (Suturing: G1-G6, G8-G11; G7 does not occur).
classes: [1, 2, 3, 4, 5, 6, 8, 9, 10, 11]
source:
  _target_: surgact.data.synthetic.SyntheticSource
  seed: 0
  users: BCDEFGHI
  trials_per_user: [4, 5]
  mean_duration_s: 50.0
  # Scales noise and user-style variation: higher is harder.
  difficulty: 1.0
  # Unlabeled frames before the first / after the last segment (range drawn per trial).
  pre_post_frames: [10, 60]
