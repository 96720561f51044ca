# @package _global_
# How model=recognition trains: the defaults of conf/trainer/ and conf/callbacks/ as they are.
