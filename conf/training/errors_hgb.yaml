# @package _global_
# model=errors_hgb trains no Lightning module (its settings: conf/model/errors_hgb.yaml): nothing to set.
