# Real JIGSAWS Needle_Passing (+ COMPASS context): the jigsaws config with its task; classes and
# context states come from the per-task table (surgact.data.jigsaws_surgical_tasks).
defaults:
  - jigsaws
  - _self_

surgical_task: Needle_Passing
