# Submitit's local executor (pip install hydra-submitit-launcher): the job path of `slurm` (each
# job pickled by submitit, run in its own process, its result pickled back, logs under
# <sweep dir>/.submitit/<job id>/), on this machine and without Slurm: to try a Slurm sweep
# before submitting it. Every job starts at once (cpus_per_task is not enforced here), so on one
# machine use `parallel` for real work.
#   python train.py -m --config-dir sweeps --config-name ci_table1 hydra/launcher=submitit_local
defaults:
  - submitit_local

timeout_min: 240
cpus_per_task: 1
