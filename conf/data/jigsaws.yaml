# Real JIGSAWS (+ COMPASS context, + released video features). The node is the source it builds,
# surgact.data.jigsaws.JigsawsSource (its settings, each declared once here), plus `name` and
# `classes` (the run's, not the source's). Point root at the folder that holds <Task>/ (e.g.
# ../shared/data/JIGSAWS) and compass_root at the COMPASS checkout.
_target_: surgact.data.jigsaws.JigsawsSource
name: jigsaws
root: ???
compass_root: null
# Suturing | Needle_Passing | Knot_Tying: classes and COMPASS states follow it
# (surgact.data.jigsaws_surgical_tasks, the one per-task table).
surgical_task: Suturing
# Roots of released video-feature files, one per modality (null: not available).
video:
  vres: null
  vspatial: null
  vseg: null
# V_Spatial split folder of each held-out user, e.g. {B: Split_1, C: Split_2, ...}: each split's
# CNN was trained without one user, so a fold must read the split of its test user (the
# release's split lists name each split's test trials). null: the root has one copy per trial.
vspatial_splits: null
# Largest video/kinematics length difference (frames) fixed by truncating to the shorter.
video_tolerance: 5
# Gesture ids of the classes; default: the task's (Suturing G1-G6, G8-G11). A gesture of the data
# missing here is refused before training, naming every file that has it.
classes: ${surgact_surgical_task:${data.surgical_task},classes}
# Folder caching the parsed kinematics (one .npy per trial, keyed by the file's content) to
# skip re-parsing the text files on every load; null parses every time. Never changes results.
cache_dir: null
# Trials left out, e.g. [Knot_Tying_C002], or with reasons {Knot_Tying_C002: "video cut short"};
# results.json records them (excluded). Every file must otherwise cover the frames that are used
# (up to the transcript's last labelled frame); an unlabelled tail need not be covered.
exclude: null
# Folder of the executional-error labels (holding <task>/error_*_G<k>.csv, e.g.
# ../shared/data/ERRORS): needed by task=errors only (surgact.data.error_labels).
errors_root: null
