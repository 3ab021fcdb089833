"""The simulator: generated MuJoCo robots, terrains and the ``LocoEnv`` gymnasium env.

Needs the ``sim`` extra (mujoco, gymnasium). The gymnasium id ``locodata/LocoEnv-v0`` makes
``gymnasium.make("locodata/LocoEnv-v0", robot="go1", terrain="stairs:0.13")`` work. Experts
that drive the env live one floor up, in :mod:`locodata.experts`.

Example:
    >>> from locodata.sim import LocoEnv
    >>> from locodata.experts import make_expert
    >>> env = LocoEnv("go1", "flat", command=(1.0, 0, 0), episode_seconds=2.0)
    >>> expert = make_expert("auto", env.robot, env.terrain)
    >>> obs, info = env.reset(seed=0)
    >>> expert.reset(env.robot, env.terrain, seed=0)
    >>> obs, reward, terminated, truncated, info = env.step(expert.act(obs, info["privileged"]))
"""

from __future__ import annotations

from locodata.errors import require

require("mujoco", "sim")
require("gymnasium", "sim")

from locodata.sim.env import LocoEnv  # noqa: E402
from locodata.sim.pushes import PushConfig  # noqa: E402
from locodata.sim.robot_model import CONTROL_DT, ModelInfo, build_model, build_spec  # noqa: E402
from locodata.sim.terrains import Terrain, check_feasible, make_terrain  # noqa: E402

ENV_ID = "locodata/LocoEnv-v0"


def _register_gym() -> None:
    import gymnasium  # noqa: PLC0415 - gymnasium (the sim extra)

    if ENV_ID not in gymnasium.registry:
        gymnasium.register(id=ENV_ID, entry_point="locodata.sim.env:LocoEnv")


_register_gym()

__all__ = [
    # the env
    "ENV_ID", "LocoEnv", "PushConfig",
    # the robot model
    "CONTROL_DT", "ModelInfo", "build_model", "build_spec",
    # terrains
    "Terrain", "check_feasible", "make_terrain",
]
