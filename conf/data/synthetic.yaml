# The embedded default dataset: deterministic JIGSAWS-like trials of one task (no download). The
# node is the source it builds, surgact.data.synthetic.SyntheticSource (its settings), plus `name`
# and `classes` (the run's, not the source's).
_target_: surgact.data.synthetic.SyntheticSource
name: synthetic
# Suturing | Needle_Passing | Knot_Tying: the generated grammar (classes, gesture order, context
# states) and users follow the task (surgact.data.jigsaws_surgical_tasks).
surgical_task: Suturing
# Gesture ids of the task's classes (default: the task's; Suturing G1-G6, G8-G11).
classes: ${surgact_surgical_task:${data.surgical_task},classes}
seed: 0
# The task's users (Needle_Passing has no user G); any distinct letters work.
users: ${surgact_surgical_task:${data.surgical_task},users}
trials_per_user: [4, 5]
mean_duration_s: 50.0
# Scales noise and user-style variation: higher is harder.
difficulty: 1.0
# Unlabeled frames before the first / after the last segment (range drawn per trial).
pre_post_frames: [10, 60]
