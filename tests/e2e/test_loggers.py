"""``logger=tensorboard|csv|mlflow|many``: each option writes its files under the run's
output_dir (a 1-epoch tiny synthetic run), and every logger path is an interpolation of
``output_dir`` (so a moved run folder keeps its config key)."""

from __future__ import annotations

import csv
from pathlib import Path

import pytest
from factories import SMALL_NET, TINY_RUN, compose_cfg
from omegaconf import OmegaConf

from surgact.experiment.loop import run

# the tiny run with the loggers left to each test
TINY = [o for o in TINY_RUN if o != "~logger"]
TINY += ["++data.mean_duration_s=20", *SMALL_NET, "features=k14"]
OPTIONS = {
    "tensorboard": ["tensorboard"],
    "csv": ["csv"],
    "mlflow": ["mlflow"],
    "wandb": ["wandb"],
    "many": ["tensorboard", "csv"],
}


def test_tensorboard_is_the_default(tmp_path: Path) -> None:
    assert list(compose_cfg(*TINY, out=tmp_path).logger) == ["tensorboard"]


@pytest.mark.parametrize("option", list(OPTIONS))
def test_logger_paths_follow_output_dir(option: str, tmp_path: Path) -> None:
    cfg = compose_cfg(*TINY, f"logger={option}", out=tmp_path)
    assert list(cfg.logger) == OPTIONS[option]
    for name, conf in OmegaConf.to_container(cfg.logger, resolve=False).items():
        paths = [
            v for k, v in conf.items() if k in ("save_dir", "tracking_uri", "artifact_location")
        ]
        assert conf.get("offline", True) is True  # W&B: nothing leaves the machine
        assert paths and all("${output_dir}" in p for p in paths), (name, conf)


def _tensorboard_hparams(folder: Path) -> dict[str, tuple[str, object]]:
    """The hparams of the run's TensorBoard session: name -> (kind of value, value)."""
    from tensorboard.backend.event_processing.event_file_loader import EventFileLoader
    from tensorboard.plugins.hparams import plugin_data_pb2

    found: dict[str, tuple[str, object]] = {}
    for path in folder.glob("events.out.tfevents.*"):
        for event in EventFileLoader(str(path)).Load():
            for value in event.summary.value:
                if value.tag == "_hparams_/session_start_info":
                    content = value.metadata.plugin_data.content
                    info = plugin_data_pb2.HParamsPluginData.FromString(content)
                    for name, v in info.session_start_info.hparams.items():
                        kind = v.WhichOneof("kind")
                        found[name] = (kind, getattr(v, kind))
    return found


def _written(out: Path) -> set[str]:
    found = set()
    if list((out / "tensorboard" / "fold_B").glob("events.out.tfevents.*")):
        # hparams as numbers where they are numbers (the hparams table sorts them)
        hparams = _tensorboard_hparams(out / "tensorboard" / "fold_B")
        assert hparams["model.net.d_model"] == ("number_value", 16.0), hparams
        assert hparams["model.net.tcn_channels"] == ("string_value", "[16]"), hparams
        found.add("tensorboard")
    metrics = out / "csv" / "fold_B" / "metrics.csv"
    if metrics.is_file():
        with metrics.open() as f:
            header = next(csv.reader(f))
        assert {"val/loss", "test/acc", "test/f1@10", "chosen/val_acc"} <= set(header), header
        assert not [h for h in header if h.startswith("test/val_")], header
        found.add("csv")
    if (out / "mlflow.db").is_file():
        found.add("mlflow")
    if list(out.glob("wandb/offline-run-*/run-*.wandb")):
        found.add("wandb")
    return found


@pytest.mark.parametrize("option", list(OPTIONS))
def test_each_logger_option_writes_its_files(option: str, tmp_path: Path) -> None:
    if option in ("mlflow", "wandb"):
        pytest.importorskip(option, reason=f"logger={option} needs the {option} extra")
    run(compose_cfg(*TINY, f"logger={option}", out=tmp_path))
    assert _written(tmp_path) == set(OPTIONS[option])
    if option == "mlflow":
        from mlflow.tracking import MlflowClient

        client = MlflowClient(f"sqlite:///{tmp_path}/mlflow.db")
        experiment = client.get_experiment_by_name("recognition/k14")
        (found,) = client.search_runs([experiment.experiment_id])
        assert found.info.run_name == "fold_B" and found.info.status == "FINISHED"
        assert {"val/loss", "test/acc", "test/f1_at_10"} <= set(found.data.metrics)
        assert Path(experiment.artifact_location.removeprefix("file://")).parent == tmp_path
        # the README's mlartifacts/: the fold's checkpoints, logged as the run's artifacts
        logged = {a.path for a in client.list_artifacts(found.info.run_id)}
        assert {"best", "last"} <= logged, logged
        run_dir = tmp_path / "mlartifacts" / found.info.run_id / "artifacts"
        assert (run_dir / "best" / "best.ckpt").is_file()
