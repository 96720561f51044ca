# Ray (pip install hydra-ray-launcher): one Ray task per job (= table row), each running its folds.
# address null starts a Ray instance on this machine; RAY_ADDRESS=auto (or ray://head:10001)
# joins a running cluster (`ray start --head` on the head node, `ray start --address=...` on the
# others). The results land in the sweep dir, which must be on storage shared by the nodes.
#   RAY_ADDRESS=auto python train.py -m --config-dir sweeps --config-name table1_recognition \
#     hydra/launcher=ray_cluster
# Note: hydra-ray-launcher 1.2.2 pins cloudpickle<3, which conflicts with joblib>=1.5; install it
# in its own environment rather than beside hydra-joblib-launcher.
defaults:
  - ray

ray:
  init:
    address: ${oc.env:RAY_ADDRESS,null}
  remote:
    num_cpus: 2
    num_gpus: 0
