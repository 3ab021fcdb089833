"""Fixtures of the simulation tests (tests/sim/)."""

from __future__ import annotations

import gymnasium  # noqa: F401 - the sim extra (in dev) must be installed
import mujoco  # noqa: F401 - the sim extra (in dev) must be installed
