# Real JIGSAWS tasks at once (+ COMPASS context), for fold_protocol=loto: test on one task, train
# on the others. data.root holds <Task>/ folders, data.compass_root Datasets/dV/<Task>/.
name: jigsaws_tasks
root: ???
compass_root: null
surgical_tasks: [Suturing, Needle_Passing, Knot_Tying]
# Gesture ids: the union of the tasks' classes (the gesture vocabularies differ between tasks).
classes: ${surgact_task:${data.surgical_tasks},classes}
cache_dir: null
source:
  _target_: surgact.data.multitask.MultiTaskSource
  surgical_tasks: ${data.surgical_tasks}
  per_task:
    _target_: surgact.data.jigsaws.JigsawsSource
    _partial_: true
    root: ${data.root}
    compass_root: ${data.compass_root}
    cache_dir: ${data.cache_dir}
