# @package _global_
# How model=context trains: the defaults of conf/trainer/ and conf/callbacks/ as they are.
