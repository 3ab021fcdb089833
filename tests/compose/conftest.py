"""Shared synthetic pools for the composer tests (small: 3 episodes per robot × terrain)."""

from __future__ import annotations

import pytest

from locodata.dataset.synthetic import make_synthetic_dataset

POOL_ROBOTS = ("go1", "aliengo", "stoch3", "b2")
POOL_TERRAINS = ("flat", "stairs:0.13", "stairs:0.17")


def make_pool(path, **kwargs):
    """A synthetic pool of the paper's four training robots on flat and both stair heights."""
    options = dict(robots=POOL_ROBOTS, terrains=POOL_TERRAINS, episodes_per_group=3,
                   length=(20, 40), seed=0)
    options.update(kwargs)
    return make_synthetic_dataset(path, **options)


@pytest.fixture(scope="session")
def pool(tmp_path_factory):
    """A read-only pool shared by the tests that do not change their source."""
    return make_pool(tmp_path_factory.mktemp("pool") / "pool")


@pytest.fixture()
def private_pool(tmp_path):
    """A pool a test may modify."""
    return make_pool(tmp_path / "private-pool")
