"""Feature part kgeo: analytic curves, frames, causality, the per-frame form, the live path."""

from __future__ import annotations

import numpy as np
import pytest
from factories import compose_cfg

from surgact.data import jigsaws_format
from surgact.data import kinematic_geometry as kg
from surgact.data.features import frame_features, validate_parts
from surgact.errors import ConfigError

FPS = kg.FPS


def column(name: str, tool: str = "psm_left") -> int:
    return kg.NAMES.index(f"{tool}_{name}")


def kinematics(
    left: np.ndarray,
    right: np.ndarray | None = None,
    rot_left: np.ndarray | None = None,
    rot_right: np.ndarray | None = None,
    gripper_left: np.ndarray | None = None,
) -> np.ndarray:
    """``[T, 76]`` float64 kinematics with the two tool tips at ``left``/``right`` ``[T, 3]``,
    rotations ``[3, 3]`` (identity by default), every other column 0."""
    T = len(left)
    k = np.zeros((T, jigsaws_format.N_COLUMNS))
    right = np.zeros((T, 3)) if right is None else right
    for tool, pos, rot in (("psm_left", left, rot_left), ("psm_right", right, rot_right)):
        first = jigsaws_format.column_index(f"{tool}_pos_x")
        k[:, first : first + 3] = pos
        r = jigsaws_format.column_index(f"{tool}_rot_r11")
        k[:, r : r + 9] = (np.eye(3) if rot is None else rot).reshape(9)
    if gripper_left is not None:
        k[:, jigsaws_format.column_index("psm_left_gripper_angle")] = gripper_left
    return k


def helix(radius: float, pitch: float, omega: float, T: int) -> np.ndarray:
    t = np.arange(T) / FPS
    return np.stack(
        [radius * np.cos(omega * t), radius * np.sin(omega * t), pitch * omega * t], axis=1
    )


def test_a_helix_has_its_constant_curvature_and_torsion():
    r, c = 0.01, 0.004  # metres; z = c * angle
    values = kg.kinematic_geometry(kinematics(helix(r, c, 1.0, 300)))[kg.HISTORY :]
    kappa, tau = values[:, column("curvature")], values[:, column("torsion")]
    np.testing.assert_allclose(kappa, r / (r**2 + c**2), rtol=0.01)  # 86.2 / m
    np.testing.assert_allclose(tau, c / (r**2 + c**2), rtol=0.01)  # 34.5 / m
    speed = np.hypot(r, c)  # |v| = omega * sqrt(r^2 + c^2), omega = 1 rad/s
    np.testing.assert_allclose(values[:, column("speed")], speed, rtol=0.01)
    np.testing.assert_allclose(values[:, column("acceleration")], r, rtol=0.01)  # omega^2 r


def test_a_circle_has_no_torsion_and_a_line_no_curvature():
    circle = kg.kinematic_geometry(kinematics(helix(0.02, 0.0, 1.0, 200)))[kg.HISTORY :]
    np.testing.assert_allclose(circle[:, column("curvature")], 1 / 0.02, rtol=0.01)
    assert np.abs(circle[:, column("torsion")]).max() < 1e-6
    t = (np.arange(200) / FPS)[:, None]
    direction = np.array([[0.6, -0.8, 0.0]])
    for path in (0.01 * t * direction, 0.02 * t**2 * direction):  # steady, accelerating
        line = kg.kinematic_geometry(kinematics(0.05 + path))[kg.HISTORY :]
        assert np.abs(line[:, column("curvature")]).max() < 1e-6
        assert line[:, column("speed")].min() > 0.009


def test_derivatives_of_a_cubic_and_a_still_tool():
    t = np.arange(120) / FPS
    b = 0.05  # x = b t^3: the third backward difference is exactly 6 b
    cubic = np.stack([b * t**3, np.zeros_like(t), np.zeros_like(t)], axis=1)
    values = kg.kinematic_geometry(kinematics(cubic, gripper_left=0.3 * t))[kg.HISTORY :]
    np.testing.assert_allclose(values[:, column("jerk")], 6 * b, rtol=1e-6)
    np.testing.assert_allclose(values[:, column("gripper_velocity")], 0.3, rtol=1e-6)
    still = kg.kinematic_geometry(kinematics(np.full((60, 3), 0.03)))
    for name in ("speed", "acceleration", "jerk", "curvature", "torsion", "gripper_velocity"):
        assert not still[:, column(name)].any(), name
    rng = np.random.default_rng(0)  # nearly still: micrometre jitter
    jitter = kg.kinematic_geometry(kinematics(0.03 + 1e-6 * rng.standard_normal((300, 3))))
    assert np.isfinite(jitter).all()
    assert np.abs(jitter[:, column("curvature")]).max() <= kg.CURVATURE_MAX
    assert np.abs(jitter[:, column("torsion")]).max() <= kg.TORSION_MAX


def test_rotations_and_the_other_tool_in_each_tool_frame():
    T = 40
    quarter = np.array([[0.0, -1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 1.0]])  # 90 deg about z
    t = (np.arange(T) / FPS)[:, None]
    left = np.full((T, 3), 0.01)
    right = left + np.array([[0.02, 0.0, 0.01]]) + t * np.array([[0.03, 0.0, 0.0]])
    values = kg.kinematic_geometry(kinematics(left, right, rot_left=quarter))[kg.HISTORY :]
    rot6 = [column(f"rot6_{i}", "psm_right") for i in range(6)]
    np.testing.assert_array_equal(values[:, rot6], np.tile([1, 0, 0, 0, 1, 0], (len(values), 1)))
    np.testing.assert_allclose(
        values[:, [column(f"rot6_{i}") for i in range(6)]],
        np.tile([0, 1, 0, -1, 0, 0], (len(values), 1)),
    )
    # R^T (p_right - p_left): world x is the left tool's -y, world z its z
    rel = values[:, [column(f"rel_pos_{a}") for a in "xyz"]]
    offset = (right - left)[kg.HISTORY :]
    np.testing.assert_allclose(
        rel, np.stack([offset[:, 1], -offset[:, 0], offset[:, 2]], 1), atol=1e-7
    )
    vel = values[:, [column(f"rel_vel_{a}") for a in "xyz"]]
    np.testing.assert_allclose(vel, np.tile([0.0, -0.03, 0.0], (len(values), 1)), atol=1e-6)
    # seen from the right tool (identity rotation): the left one at minus the offset, still
    back = values[:, [column(f"rel_pos_{a}", "psm_right") for a in "xyz"]]
    np.testing.assert_allclose(back, -offset, atol=1e-7)
    back_vel = values[:, [column(f"rel_vel_{a}", "psm_right") for a in "xyz"]]
    np.testing.assert_allclose(back_vel, np.tile([-0.03, 0.0, 0.0], (len(values), 1)), atol=1e-6)


def random_kinematics(T: int, seed: int) -> np.ndarray:
    rng = np.random.default_rng(seed)
    k = np.cumsum(rng.normal(0, 1e-3, (T, jigsaws_format.N_COLUMNS)), axis=0)
    return k.astype(np.float32)


def test_a_value_depends_on_past_frames_only():
    k = random_kinematics(200, 1)
    changed = k.copy()
    changed[101:] = random_kinematics(99, 2)
    a, b = kg.kinematic_geometry(k), kg.kinematic_geometry(changed)
    np.testing.assert_array_equal(a[:101], b[:101])
    assert (a[101] != b[101]).any()
    # and on no frame more than HISTORY - 1 back
    late = k.copy()
    late[: 101 - kg.HISTORY + 1] += 1.0
    np.testing.assert_array_equal(kg.kinematic_geometry(late)[101:], a[101:])


def test_frame_by_frame_equals_the_batch_bit_for_bit():
    stream = kg.GeometryStream()
    for seed, T in ((3, 150), (4, 7)):  # a trial shorter than the history too
        k = random_kinematics(T, seed)
        stream.reset()
        pushed = np.stack([stream.push(row).copy() for row in k])
        np.testing.assert_array_equal(pushed, kg.kinematic_geometry(k))
    out = np.zeros(kg.WIDTH, dtype=np.float32)
    assert stream.push(k[0], out) is out


def test_the_part_is_a_frame_feature_and_bad_input_is_refused():
    from factories import make_trial

    trial = make_trial("Suturing_B001", n_frames=80)
    features = frame_features(trial, ["k14", "kgeo"])
    assert features.shape == (80, 14 + kg.WIDTH)
    np.testing.assert_array_equal(features[:, 14:], kg.kinematic_geometry(trial.kinematics))
    assert validate_parts(["kgeo", "c"]) == ["kgeo", "c"]
    with pytest.raises(ConfigError, match="76 kinematic columns"):
        kg.kinematic_geometry(np.zeros((10, 14), dtype=np.float32))
    with pytest.raises(ConfigError, match="76 kinematic columns"):
        kg.GeometryStream().push(np.zeros(14, dtype=np.float32))


@pytest.mark.parametrize("future", [0, 6])
def test_the_live_path_computes_kgeo_from_raw_frames(future):
    """Raw 76-column frames into the streaming API: every pushed frame's feature vector equals
    the offline one (parts in any order), so the gestures equal those of the offline vectors
    pushed directly; ``reset()`` starts the geometry's history again."""
    import torch
    from factories import make_trial, net_kwargs

    from surgact.models.recognition_offline import OfflineEnsemble
    from surgact.runtime.bounded_stream import BoundedFutureStep
    from surgact.runtime.pipeline import StreamingPipeline

    parts = ["kgeo", "k14", "c"]
    torch.manual_seed(0)
    small = dict(channels=8, n_layers=3, n_stages=2, frame_step=3, future=future)
    net = OfflineEnsemble(kg.WIDTH + 14 + 5, 10, **net_kwargs("recognition_offline", **small))
    graph = BoundedFutureStep(net.eval())
    trial = make_trial("Suturing_B001", n_frames=95)
    trial.kinematics = random_kinematics(95, 5)
    features = frame_features(trial, parts)
    meta = {
        "features": parts,
        "classes": list(range(10)),
        "window": 30,
        "held_out": "B",
        "scaler_mean": features.mean(0).tolist(),
        "scaler_scale": (features.std(0) + 1.0).tolist(),
    }
    pipe = StreamingPipeline(graph, meta, threads=None)

    def stream(raw: bool) -> np.ndarray:
        pipe.reset()
        gestures = []
        for i, vector in enumerate(features):
            row = pipe.n_frames % len(pipe._raw)
            frame = (
                {"kinematics": trial.kinematics[i], "c": vector[-5:]}
                if raw
                else {"features": vector}
            )
            result = pipe.push(frame)
            np.testing.assert_array_equal(pipe._raw[row], vector)
            if result is not None:
                gestures.append(result.gestures)
        return np.concatenate(gestures)

    offline = stream(raw=False)
    assert len(offline) == (90 if future == 0 else 60)  # the last window waits for its future
    np.testing.assert_array_equal(stream(raw=True), offline)
    np.testing.assert_array_equal(stream(raw=True), offline)
    with pytest.raises(ConfigError, match="76 raw columns"):
        pipe.push({"kinematics": np.zeros(14, dtype=np.float32), "c": np.zeros(5)})


def compose_run(tmp_path, overrides: list[str]) -> dict:

    from surgact.experiment.loop import run

    cfg = compose_cfg(
        *overrides, "fold=B", "latency_windows=0", "figures=false", f"output_dir={tmp_path}"
    )
    return run(cfg)


@pytest.mark.slow
def test_k14_kgeo_trains_the_causal_recognizer_end_to_end(tmp_path):
    import json

    results = compose_run(
        tmp_path,
        [
            "model=recognition_offline",
            "features=k14_kgeo",
            "trainer.max_epochs=8",
            "data.users=BCDE",
            "data.trials_per_user=[3,3]",
            "data.mean_duration_s=40",
            "model.net.channels=16",
            "model.net.n_layers=6",
            "model.net.n_stages=2",
            "model.net.frame_step=3",
            "model.net.future=30",
            "task.datamodule.augmentation.speed=0",  # it would leave kgeo as it was: refused
        ],
    )
    fold = json.loads((tmp_path / "folds" / "fold_B.json").read_text())
    targets = np.concatenate([np.array(p["target"]) for p in fold["predictions"].values()])
    majority = np.bincount(targets).max() / len(targets) * 100
    acc = results["per_fold"]["B"]["acc"]
    assert acc > majority + 15, f"accuracy {acc:.1f} vs majority class {majority:.1f}"


@pytest.mark.slow
@pytest.mark.parametrize(
    ("task", "overrides"),
    [
        ("Needle_Passing", ["features=k14_kgeo_c"]),  # the window recognizer
        (
            "Knot_Tying",
            [
                "task=prediction",
                "features=k14_g",
                "features.name=k14_kgeo_g",
                "features.parts=[k14,kgeo,g]",
                "task.gestures=gt",
            ],
        ),
    ],
)
def test_other_tasks_and_models_take_kgeo(tmp_path, task, overrides):
    results = compose_run(
        tmp_path,
        [
            *overrides,
            f"data.surgical_task={task}",
            "trainer.max_epochs=1",
            "++data.users=BCD",
            "++data.trials_per_user=[2,2]",
            "++data.mean_duration_s=30",
        ],
    )
    assert np.isfinite(results["per_fold"]["B"]["acc"])
    from surgact.runtime.run_folder import checkpoint_meta

    ckpt = next(tmp_path.glob("folds/fold_B/checkpoints/*.ckpt"))
    meta = checkpoint_meta(ckpt)
    assert [p for p in meta["features"] if p != "g"][:2] == ["k14", "kgeo"]
    assert len(meta["scaler_mean"]) == 14 + kg.WIDTH + (5 if "c" in meta["features"] else 0)
