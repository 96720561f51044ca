# Slurm (pip install hydra-submitit-launcher): one Slurm array task per job (= table row), each
# running its 8 folds. A task that times out or is preempted is requeued (max_num_timeout) and
# resumes: finished folds are reused, the interrupted one is redone.
#   python train.py -m --config-dir sweeps --config-name table1_recognition hydra/launcher=slurm \
#     hydra.launcher.partition=gpu hydra.launcher.gpus_per_node=1 trainer.accelerator=gpu
# Submission logs: <sweep dir>/.submitit/<job id>/.
defaults:
  - submitit_slurm

_target_: hydra_plugins.surgact_launchers.SlurmLauncher  # a refused job in one line (src/hydra_plugins/surgact_launchers)

partition: ${oc.env:SLURM_PARTITION,null}
account: ${oc.env:SLURM_ACCOUNT,null}
timeout_min: 240
cpus_per_task: 4
gpus_per_node: null
mem_gb: 16
array_parallelism: 32
max_num_timeout: 3
