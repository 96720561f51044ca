# The embedded dataset with several tasks at once (for fold_protocol=loto: test on one task, train
# on the others): one SyntheticSource per task, each with its task's users and grammar.
name: synthetic_tasks
surgical_tasks: [Suturing, Needle_Passing, Knot_Tying]
# Gesture ids: the union of the tasks' classes (the gesture vocabularies differ between tasks).
classes: ${surgact_task:${data.surgical_tasks},classes}
source:
  _target_: surgact.data.multitask.MultiTaskSource
  surgical_tasks: ${data.surgical_tasks}
  per_task:
    _target_: surgact.data.synthetic.SyntheticSource
    _partial_: true
    seed: 0
    trials_per_user: [4, 5]
    mean_duration_s: 50.0
    difficulty: 1.0
    pre_post_frames: [10, 60]
