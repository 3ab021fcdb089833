"""Fixtures for the format-core tests (small datasets; copy before modifying)."""

from __future__ import annotations

from pathlib import Path

import pytest

from locodata.dataset.synthetic import make_synthetic_dataset


@pytest.fixture(scope="session")
def pool(tmp_path_factory) -> Path:
    """Four robots × two terrains × two episodes of 15-40 frames (read-only)."""
    root = tmp_path_factory.mktemp("core-pool") / "pool"
    make_synthetic_dataset(root, robots=("go1", "aliengo", "stoch3", "b2"),
                           terrains=("flat", "stairs:0.13"), episodes_per_group=2,
                           length=(15, 40), seed=3, commit_every=4)
    return root
