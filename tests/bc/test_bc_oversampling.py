"""Oversampling windows in which a foot changes level (crosses a riser): marks, draws, training."""

from __future__ import annotations

import numpy as np
import pytest

from locodata import robots
from locodata.bc.training.config import TrainConfig
from locodata.bc.training.oversampling import WindowWeights, level_changes
from locodata.dataset.opener import open_dataset
from locodata.dataset.synthetic import synthetic_episode
from locodata.dataset.writer import DatasetWriter
from locodata.errors import LocoDataError
from locodata.format.features import OPTIONAL_FEATURES
from locodata.format.terrain import TerrainSpec

EVENT = 37  # the frame of each episode where the front-left foot steps onto a tread


@pytest.fixture(scope="module")
def stairs(tmp_path_factory):
    root = tmp_path_factory.mktemp("risers") / "pool"
    rng = np.random.default_rng(0)
    spec, terrain = robots.get("aliengo"), TerrainSpec.parse("stairs:0.13")
    feats = {n: OPTIONAL_FEATURES[n] for n in ("action_applied", "foot_ground_height")}
    with DatasetWriter(root, fps=50.0, robots=[spec], features=feats) as w:
        for _ in range(6):
            arrays = synthetic_episode(spec, terrain, 200, rng, privileged=False)
            arrays["action_applied"] = arrays["action"]
            ground = np.zeros((200, 4), np.float32)
            ground[EVENT:, 0] = 0.13
            arrays["foot_ground_height"] = ground
            w.begin_episode(robot_id="aliengo", terrain=terrain, expert="synthetic",
                            command=arrays["command"][0], seed=1)
            w.add_steps(**arrays)
            w.end_episode(success=True, termination="success")
    return open_dataset(root)


def test_level_changes_mark_the_frame_a_foot_changes_level():
    heights = np.zeros((5, 4))
    heights[3:, 2] = 0.13
    heights[4, 1] = 0.01  # below the 2 cm step: not a level change
    assert level_changes(heights).tolist() == [False, False, False, True, False]


def _hit_fraction(weights: WindowWeights, tbptt: int, seed: int = 0) -> float:
    rows, starts = weights.draw(np.random.default_rng(seed), 4000)
    return float(np.mean((starts <= EVENT) & (starts + tbptt > EVENT)))


def test_oversampling_draws_the_marked_windows_k_times_as_often(stairs):
    plain, boosted = WindowWeights(stairs, 1.0, 20), WindowWeights(stairs, 10.0, 20)
    # 20 of 181 starts see the event: ~11 % plain; with weight 10, 200 / (200 + 161) ~ 55 %
    assert _hit_fraction(plain, 20) == pytest.approx(20 / 181, abs=0.02)
    assert _hit_fraction(boosted, 20) == pytest.approx(200 / 361, abs=0.03)
    assert boosted.marked == pytest.approx(20 / 181)


def test_training_with_oversampling_runs_and_is_checked(stairs, tmp_path):
    import torch

    from locodata.bc.training.trainer import train

    torch.set_num_threads(1)
    with pytest.raises(LocoDataError, match="needs sampling='windows'"):
        TrainConfig(data=stairs.uri, out=str(tmp_path / "x"), oversample_level_changes=4.0)
    with pytest.raises(LocoDataError, match=">= 1"):
        TrainConfig(data=stairs.uri, out=str(tmp_path / "x"), sampling="windows",
                    oversample_level_changes=0.5)
    rep = train(TrainConfig(data=stairs.uri, out=str(tmp_path / "run"), steps=2, batch=4,
                            window=20, sampling="windows", oversample_level_changes=5.0,
                            layout="groq57_applied", save_every=2, log_every=1,
                            model={"emb_dim": 16, "gru_hidden": 16, "mlp_hidden": 32}))
    assert rep.epochs == 2
