# Local parallel sweeps (pip install hydra-joblib-launcher): one process per job (= table row);
# each job runs its folds in turn with `threads` torch threads (1 by default).
#   python train.py -m --config-dir sweeps --config-name table1_recognition hydra/launcher=parallel
# Jobs at once: SURGACT_JOBS (default 2), or hydra.launcher.n_jobs=N.
defaults:
  - joblib

n_jobs: ${oc.decode:${oc.env:SURGACT_JOBS,2}}
prefer: processes
