# MLflow, offline, its store under the run: a SQLite database <output_dir>/mlflow.db (MLflow's
# local backend; its plain-folder store is in maintenance mode and refused by MLflow 3) and
# artifacts in <output_dir>/mlartifacts. One MLflow run per fold, named fold_<U>, in the
# experiment <task>/<features>; each run's checkpoints (best, and the last epoch's) are logged as
# its artifacts when the fold's training ends. Browse (the UI needs the full `mlflow` package,
# which the `mlflow` extra installs): `mlflow ui --backend-store-uri sqlite:///<output_dir>/mlflow.db`.
mlflow:
  _target_: lightning.pytorch.loggers.MLFlowLogger
  experiment_name: ${task.name}/${features.name}
  tracking_uri: sqlite:///${output_dir}/mlflow.db
  artifact_location: ${output_dir}/mlartifacts
  log_model: true
