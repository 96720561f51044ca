# @package _global_
# The one folder scheme of every sweep (each sweep lists `- folders` in its defaults):
#   multirun/<tree>/<data.name>/<data.surgical_task>/<fold_protocol>/<model option>/<features>/
#     [<axes>/]seed_<seed>/
# <tree> is hydra.job.name, which each sweep sets (sweeps that share a tree share their folders,
# e.g. Tables II and III); a sweep with axes of its own (the observed-gesture source, the
# horizon, the future) adds them to `subdir` and nothing else. The folders are fixed, never
# time-stamped, so re-running a command resumes it. Own tree for changed settings:
# `hydra.job.name=<name>`.
# The model option is read as ${hydra.runtime.choices.model}, not ${hydra:...}: the launcher
# resolves `dir` before Hydra's config is set (multirun.yaml lands in the defaults' folder).
hydra:
  job:
    name: ???
  sweep:
    dir: multirun/${hydra.job.name}/${data.name}/${oc.select:data.surgical_task,tasks}/${fold_protocol}/${hydra.runtime.choices.model}
    subdir: ${features.name}/seed_${seed}
