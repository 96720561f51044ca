# @package _global_
# model=recognition_hgb trains no Lightning module (its settings: conf/model/recognition_hgb.yaml): nothing to set.
