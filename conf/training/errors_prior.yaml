# @package _global_
# model=errors_prior trains no Lightning module (its settings: conf/model/errors_prior.yaml): nothing to set.
