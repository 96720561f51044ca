# The embedded dataset with several tasks at once (for fold_protocol=loto: test on one task, train
# on the others). The node is the source it builds,
# surgact.data.multi_surgical_task.MultiSurgicalTaskSource: one per_surgical_task source per
# surgical task, each with its task's users and grammar and the settings below, plus `name` and
# `classes` (the run's).
_target_: surgact.data.multi_surgical_task.MultiSurgicalTaskSource
name: synthetic_tasks
surgical_tasks: [Suturing, Needle_Passing, Knot_Tying]
per_surgical_task: surgact.data.synthetic.SyntheticSource
# Gesture ids: the union of the tasks' classes (the gesture vocabularies differ between tasks).
classes: ${surgact_surgical_task:${data.surgical_tasks},classes}
seed: 0
trials_per_user: [4, 5]
mean_duration_s: 50.0
difficulty: 1.0
pre_post_frames: [10, 60]
