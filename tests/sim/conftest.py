"""Fixtures of the simulation tests (tests/sim/)."""

from __future__ import annotations

import gymnasium  # noqa: F401 - the sim extra (in dev) must be installed
import mujoco  # noqa: F401 - the sim extra (in dev) must be installed
import pytest


def write_user_mjcf(path, rename: dict[str, str], *, keep_floor: bool = False) -> str:
    """Go1's generated model saved as a plain user MJCF (no actuators, sensors or sites, and
    no floor unless ``keep_floor``) with the joints renamed by ``rename``; returns the path."""
    from locodata.sim.robot_model import build_spec

    spec, _, _, _ = build_spec("go1", "flat")
    for element in [*spec.actuators, *spec.sensors, *spec.sites]:
        spec.delete(element)
    if not keep_floor:
        for geom in [g for g in spec.geoms if g.name == "floor"]:
            spec.delete(geom)
    for old, new in rename.items():
        spec.joint(old).name = new
    path.write_text(spec.to_xml())
    return str(path)


@pytest.fixture
def user_mjcf(tmp_path):
    """``user_mjcf(rename, keep_floor=False) -> path`` of a renamed user MJCF in tmp_path."""
    return lambda rename, **kw: write_user_mjcf(tmp_path / "user_go1.xml", rename, **kw)
