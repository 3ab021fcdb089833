"""The height scan: terrain heights on a heading-frame grid, in the env, in collected data, and
through training, every policy backend and evaluation (a perceptive student's whole path)."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

import locodata
from locodata.cli import main
from locodata.collect.config import CollectConfig, CollectError
from locodata.dataset.synthetic import make_synthetic_dataset
from locodata.format.features import DEFAULT_SCAN_GRID, height_scan_feature
from locodata.format.models import FeatureSpec, ScanGrid
from locodata.sim.env import LocoEnv
from locodata.sim.height_scan import HeightScanner
from locodata.sim.terrains import make_terrain

SMALL_GRID = ScanGrid(x_min=-0.2, x_max=0.6, y_min=-0.1, y_max=0.1, spacing=0.1)  # 9 x 3


def quat_yaw(yaw: float) -> np.ndarray:
    return np.array([math.cos(yaw / 2), 0.0, 0.0, math.sin(yaw / 2)])


def test_grid_points_are_x_major_and_sized_by_the_extent():
    assert (SMALL_GRID.nx, SMALL_GRID.ny, SMALL_GRID.count) == (9, 3, 27)
    assert SMALL_GRID.points()[:4] == [(-0.2, -0.1), (-0.2, 0.0), (-0.2, 0.1), (-0.1, -0.1)]
    assert DEFAULT_SCAN_GRID.count == height_scan_feature().width == 187
    with pytest.raises(ValueError, match="whole number"):
        ScanGrid(x_min=0.0, x_max=0.25, y_min=0.0, y_max=0.0, spacing=0.1)
    with pytest.raises(ValueError, match="scan grid has 27 points for 20 values"):
        FeatureSpec(dtype="float32", shape=[20], unit="m", kind="observation", grid=SMALL_GRID)


@pytest.mark.parametrize("yaw", [0.0, 0.7, -2.0])
def test_scan_is_the_terrain_in_the_heading_frame(yaw):
    terrain = make_terrain("stairs:0.13")
    base = np.array([0.8, 0.1, 0.45])
    # pitch and roll do not move the points: the frame follows the yaw only
    tilt = np.array([math.cos(0.2), math.sin(0.2), 0.0, 0.0])
    w1, x1, y1, z1 = quat_yaw(yaw)
    w2, x2, y2, z2 = tilt
    quat = np.array([w1 * w2 - x1 * x2 - y1 * y2 - z1 * z2, w1 * x2 + x1 * w2 + y1 * z2 - z1 * y2,
                     w1 * y2 - x1 * z2 + y1 * w2 + z1 * x2, w1 * z2 + x1 * y2 - y1 * x2 + z1 * w2])
    scan = HeightScanner(SMALL_GRID, terrain).scan(base, quat)
    c, s = math.cos(yaw), math.sin(yaw)
    want = [terrain.ground_height(base[0] + c * px - s * py, base[1] + s * px + c * py) - base[2]
            for px, py in SMALL_GRID.points()]
    np.testing.assert_allclose(scan, want, atol=1e-6)
    if yaw == 0.0:  # the first riser (x = 1.0 m) lies between the rows x = +0.1 and +0.3
        ahead = scan.reshape(SMALL_GRID.nx, SMALL_GRID.ny)[:, 1]
        assert ahead[3] == pytest.approx(-0.45) and ahead[5] == pytest.approx(0.13 - 0.45)


def test_env_observes_the_scan_and_rewinds_it():
    env = LocoEnv("go1", "stairs:0.13", height_scan=SMALL_GRID, episode_seconds=1.0)
    obs, _ = env.reset(seed=2)
    assert obs["height_scan"].shape == (27,) and env.observation_space["height_scan"].shape == (27,)
    snap = env.snapshot()
    first = env.step(np.zeros(12))[0]["height_scan"].copy()
    env.step(np.zeros(12))
    env.restore(snap)
    assert np.array_equal(env.observation()[0]["height_scan"], obs["height_scan"])
    assert np.array_equal(env.step(np.zeros(12))[0]["height_scan"], first)
    assert "height_scan" not in LocoEnv("go1", "flat").reset(seed=0)[0]


def test_collect_records_the_scan_on_its_grid(tmp_path):
    grid = {"x_min": -0.2, "x_max": 0.6, "y_min": -0.1, "y_max": 0.1, "spacing": 0.1}
    assert main(["collect", "--out", str(tmp_path / "d"), "--robots", "aliengo", "--terrains",
                 "stairs:0.13", "--episodes", "2", "--seconds", "1", "--height-scan",
                 "--scan-grid", json.dumps(grid)]) == 0
    ds = locodata.open(tmp_path / "d")
    spec = ds.features["height_scan"]
    assert spec.grid == SMALL_GRID and spec.kind == "observation" and spec.width == 27
    assert locodata.validate(ds.uri) == []
    terrain = make_terrain("stairs:0.13")
    ep = ds.episode(int(ds.episode_indices[1]))
    scanner = HeightScanner(spec.grid, terrain)  # the stored scan is the terrain at the stored pose
    for t in (0, len(ep["height_scan"]) - 1):
        np.testing.assert_allclose(ep["height_scan"][t],
                                   scanner.scan(ep["base_pos"][t], ep["base_quat"][t]), atol=1e-6)
    # a resumed run records the same grid; another grid is refused
    stored = CollectConfig.resumed_from(tmp_path / "d")
    assert stored.scan_grid == SMALL_GRID
    with pytest.raises(CollectError, match="height scan grid"):
        CollectConfig.build("go1", "flat", height_scan={"x_min": 0.0})


@pytest.fixture(scope="module")
def perceptive_run(tmp_path_factory):
    import torch

    from locodata.bc import TrainConfig, train

    torch.set_num_threads(1)
    root = tmp_path_factory.mktemp("scan")
    ds = make_synthetic_dataset(root / "ds", robots=["aliengo"], terrains=["stairs:0.13"],
                                episodes_per_group=3, length=(30, 50), seed=2, privileged=True,
                                height_scan=SMALL_GRID)
    out = root / "run"
    train(TrainConfig(data=str(ds.uri), out=str(out), steps=2, batch=3, warmup=1, window=20,
                      model={"emb_dim": 16, "gru_hidden": 16, "mlp_hidden": 32},
                      layout="groq57_scan", save_every=2, log_every=2))
    return out


def test_a_perceptive_run_records_its_grid_and_every_backend_agrees(perceptive_run):
    from locodata.bc.checkpoint import scan_grid
    from locodata.bc.deploy.export import export_onnx
    from locodata.bc.deploy.policy import Policy

    assert scan_grid(perceptive_run) == SMALL_GRID
    export_onnx(perceptive_run)
    assert main(["export", str(perceptive_run), "--native"]) == 0
    env = LocoEnv("aliengo", "stairs:0.13", height_scan=SMALL_GRID, command=(0.3, 0, 0))
    actions = {}
    for backend in ("torch", "numba", "onnx"):
        policy = Policy.load(perceptive_run, backend=backend, robot="aliengo")
        assert policy.obs_dim == 57 + 27
        obs, _ = env.reset(seed=1)
        out = []
        for _ in range(15):
            out.append(policy.step(obs))
            obs = env.step(out[-1])[0]
        actions[backend] = np.array(out)
    for backend in ("numba", "onnx"):
        np.testing.assert_allclose(actions[backend], actions["torch"], atol=1e-4)
    # the scan is an input: a different terrain ahead changes the first action
    policy = Policy.load(perceptive_run, robot="aliengo")
    obs, _ = env.reset(seed=1)
    a_stairs = policy.step(obs)
    policy.reset()
    obs["height_scan"] = np.full_like(obs["height_scan"], -0.45)
    assert not np.allclose(policy.step(obs), a_stairs)


def test_evaluation_feeds_the_scan_to_a_perceptive_policy(perceptive_run):
    from locodata.eval.evaluate import evaluate

    res = evaluate(str(perceptive_run), "aliengo", "stairs:0.13", episodes=1, seconds=0.5,
                   command_vx=0.3)
    assert res.cells and res.cells[0].episodes == 1
