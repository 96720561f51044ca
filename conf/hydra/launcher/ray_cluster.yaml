# Ray on a running cluster (pip install -e '.[ray]'): one Ray task per job (= table row), each
# running its folds. Start the cluster first: `ray start --head --port=6379` on the head node,
# `ray start --address=<head>:6379` on each other node (docs/CONFIGURATION.md, "Launchers"); then
#   RAY_ADDRESS=<head>:6379 python train.py -m --config-dir sweeps --config-name table1_recognition \
#     hydra/launcher=ray_cluster
# RAY_ADDRESS unset: `auto`, the cluster last started on this machine (none found is an error,
# never a silent local run). Each worker first enters the folder the sweep was started in
# (surgact.train.enter_sweep_cwd), so relative paths mean the same on every node: every node needs
# the repository at that path, and the sweep dir on storage they all see. Each job reserves
# remote.num_cpus CPUs: its fold_workers (x threads, 1 by default).
defaults:
  - ray

ray:
  init:
    address: ${oc.env:RAY_ADDRESS,auto}
    object_store_memory: null  # the cluster's own (the launcher's default is refused on joining)
    runtime_env:
      env_vars:
        SURGACT_SWEEP_CWD: ${hydra.runtime.cwd}
      worker_process_setup_hook: surgact.train.enter_sweep_cwd
  remote:
    num_cpus: ${fold_workers}
    num_gpus: 0
