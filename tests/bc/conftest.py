"""Shared fixtures for the behaviour-cloning tests: small synthetic data, one tiny trained run."""

from __future__ import annotations

import pytest

torch = pytest.importorskip("torch")


@pytest.fixture(autouse=True)
def _one_thread():
    torch.set_num_threads(1)


@pytest.fixture(scope="session")
def syn_ds(tmp_path_factory):
    from locodata.dataset.synthetic import make_synthetic_dataset

    return make_synthetic_dataset(tmp_path_factory.mktemp("syn") / "ds", robots=["go1", "b2"],
                                  terrains=["flat", "stairs:0.13"], episodes_per_group=5,
                                  length=(30, 90), seed=3)


@pytest.fixture(scope="session")
def trained_run(syn_ds, tmp_path_factory):
    """A run trained for a few epochs (small model, window 100 kept)."""
    from bc_helpers import SMALL_MODEL

    from locodata.bc import TrainConfig, train

    torch.set_num_threads(1)
    out = tmp_path_factory.mktemp("runs") / "run"
    train(TrainConfig(data=str(syn_ds.uri), out=str(out), steps=4, batch=8, warmup=2,
                      model=SMALL_MODEL, save_every=2, log_every=2))
    return out
