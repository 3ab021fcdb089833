"""Fixtures of the evaluation tests: a synthetic pool, a composed setting, one tiny run."""

from __future__ import annotations

import gymnasium  # noqa: F401 - the sim extra (in dev) must be installed
import mujoco  # noqa: F401 - the sim extra (in dev) must be installed
import pytest
from tests_eval_helpers import TINY_MODEL, TINY_WINDOW


@pytest.fixture(scope="session")
def eval_pool(tmp_path_factory):
    """Synthetic episodes of go1, stoch3 and b2 on flat and both preset stair heights."""
    from locodata.dataset.synthetic import make_synthetic_dataset

    return make_synthetic_dataset(tmp_path_factory.mktemp("eval-pool") / "pool",
                                  robots=["go1", "stoch3", "b2"],
                                  terrains=["flat", "stairs:0.13", "stairs:0.17"],
                                  episodes_per_group=2, length=(30, 60), seed=5)


@pytest.fixture(scope="session")
def setting4(eval_pool, tmp_path_factory):
    """The paper's setting 4 (flat from Stoch3; stairs from Go1) composed from the pool."""
    import locodata

    return locodata.compose(4, [eval_pool.uri], tmp_path_factory.mktemp("s4") / "setting-4")


@pytest.fixture(scope="session")
def tiny_run(setting4, tmp_path_factory):
    """A GRoQ-LoCO run trained for two epochs on setting 4 (tiny model, window 12)."""
    import torch

    from locodata.bc import TrainConfig, train

    torch.set_num_threads(1)
    out = tmp_path_factory.mktemp("eval-runs") / "run"
    train(TrainConfig(data=str(setting4.root), out=str(out), steps=2, batch=8, warmup=1,
                      window=TINY_WINDOW, model=TINY_MODEL, save_every=2, log_every=1))
    return out
