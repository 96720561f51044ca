# Real JIGSAWS tasks at once (+ COMPASS context), for fold_protocol=loto: test on one task, train
# on the others. The node is the source it builds,
# surgact.data.multi_surgical_task.MultiSurgicalTaskSource: one per_surgical_task source per
# surgical task, each given the settings below (data.root holds <Task>/ folders,
# data.compass_root Datasets/dV/<Task>/), plus `name` and `classes` (the run's).
_target_: surgact.data.multi_surgical_task.MultiSurgicalTaskSource
name: jigsaws_tasks
surgical_tasks: [Suturing, Needle_Passing, Knot_Tying]
per_surgical_task: surgact.data.jigsaws.JigsawsSource
# Gesture ids: the union of the tasks' classes (the gesture vocabularies differ between tasks).
classes: ${surgact_surgical_task:${data.surgical_tasks},classes}
root: ???
compass_root: null
cache_dir: null
