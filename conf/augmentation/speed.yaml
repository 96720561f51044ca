# Speed perturbation only, every other setting off (conf/augmentation/default.yaml): the offline
# recognizer's recipe (why: docs/archive/2026-12-21_generalization.md). It resamples the k14
# velocities, so it takes the k14 groups (with c, ci or video parts); for other groups set
# task.datamodule.augmentation.speed=0.
defaults:
  - default
  - _self_
speed: 0.15
