# surgact: the composition root. `python train.py <group>=<option> <key>=<value> ...`
defaults:
  - data: synthetic
  - features: k14_c
  - task: recognition
  - trainer: default
  - callbacks: default
  - logger: tensorboard
  # the model option (conf/model/; the task's name unless model=...): the LightningModule, or
  # baseline, and its network only
  - model: ${task}
  # how it trains, conf/training/<model option>.yaml (epochs, model selection, the data module),
  # over trainer/callbacks/task; `training=<recipe>` picks another. (Without model=..., the
  # model option is the task's name: Hydra cannot name an interpolated choice, hence oc.select.)
  - training: ${oc.select:model,${task}}
  - _self_
  # a recipe of several groups (conf/experiment/), e.g. experiment=smoke, experiment=prediction_e2e
  - experiment: null

# all | one fold key | a list, e.g. "[B,C]": a user letter (louo), a trial number (loso), a
# surgical task (loto)
fold: all
# louo: leave one user out | loso: leave one supertrial (trial number) out | loto: leave one surgical task out
fold_protocol: louo
seed: 0
# Where results, checkpoints and TensorBoard logs go (Hydra's run dir by default).
output_dir: ${hydra:runtime.output_dir}
# Inference-time measurement: windows timed at batch 1 after training (0 to skip).
latency_windows: 200
# A figure per test trial in TensorBoard.
figures: true
# Reuse finished folds found in output_dir (same config and data hash); redo the others. In a
# new timestamped run dir, continue the newest interrupted run of this config beside it instead.
resume: true
# torch intra-op threads (null: torch's default). 1 is fastest for these small models.
threads: 1
# Folds trained at once, each in its own process (one per core is fastest). Results do not depend
# on it; only the ms_per_window column does (it is timed while other folds train).
fold_workers: 1
# What the entry point returns (the fold mean of this metric), e.g. for the Optuna sweeper:
# acc (test accuracy, plain runs) | val_acc, val_edit, ... (validation trials of the training
# users; a sweep refuses anything else) | any name the task's metrics report, e.g. auc for
# task=errors (surgact.experiment.metric_names).
objective: acc

# Run folders: outputs/<task>/<data>/<surgical task>/<model option>/<features>/<time>, so runs of
# different models (e.g. model=recognition and model=recognition_offline) never share a folder.
hydra:
  run:
    dir: outputs/${task.name}/${data.name}/${oc.select:data.surgical_task,tasks}/${hydra:runtime.choices.model}/${features.name}/${now:%Y-%m-%d_%H-%M-%S}
  sweep:
    dir: multirun/${now:%Y-%m-%d_%H-%M-%S}
    subdir: ${hydra.job.num}_${task.name}_${oc.select:data.surgical_task,tasks}_${hydra:runtime.choices.model}_${features.name}
  job:
    chdir: false
  # Hydra's record (.hydra/) and train.log are written by surgact.experiment.output.claim once
  # every check has passed, so a refused run changes nothing in its folder.
  output_subdir: null
  callbacks:
    output_folder:  # the preflight and an unwritable run folder: before Hydra creates it
      _target_: surgact.experiment.preflight.OutputFolderCheck
    new_folder:  # a folder Hydra creates for a run that is refused is removed again
      _target_: surgact.experiment.output.NewFolderRecord
  job_logging:
    handlers:
      file:
        delay: true
    root:
      handlers: [console]
