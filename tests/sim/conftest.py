"""Fixtures of the simulation tests (tests/sim/)."""

from __future__ import annotations

import pytest

pytest.importorskip("mujoco")
pytest.importorskip("gymnasium")
