"""External RL experts: an ONNX or TorchScript policy file behind an observation adapter.

The adapter turns LocoEnv's raw observation (plus privileged signals such as
``base_lin_vel``, and the policy's own previous actions) into the vector the policy was trained
on, and maps its output back to locodata's action convention, so legged_gym / Isaac Lab style
policies plug in unchanged. Built-in adapters:

- ``legged_gym`` (48): lin vel·2, ang vel·0.25, gravity, command·(2, 2, 0.25),
  (q − q_default), q̇·0.05, last action; joints leg-major (FL, FR, RL, RR × hip, thigh, calf).
- ``isaaclab`` (48): lin vel, ang vel, gravity, command, q − q_default, q̇, last action, all
  unscaled; joints type-major (all hips, then all thighs, then all calves).
- ``groq57`` (57): the paper's observation (no privileged input).

A policy is a stateless function of one float32 input ``[1, D]`` to ``[1, 12]`` outputs; its
action is ``q_target = q_default + action_scale · output`` (``action_scale`` of the adapter,
0.25 by default), converted to locodata's convention with the robot's own action scale.

Example:
    >>> expert = make_expert("onnx:policy.onnx", robot, "flat")        # doctest: +SKIP
    >>> expert = PolicyFileExpert("policy.pt", robot, "flat", adapter="isaaclab")  # doctest: +SKIP
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from locodata.errors import require
from locodata.experts.base import Expert, ExpertError
from locodata.format.models import RobotSpec
from locodata.sim.terrains import Terrain, make_terrain

SIGNAL_WIDTHS = {"joint_pos": 12, "joint_vel": 12, "last_action": 12, "last_action_2": 12,
                 "joint_torque": 12, "foot_pos": 12, "base_quat": 4, "foot_contact": 4,
                 "foot_ground_height": 4, "foot_force": 4}
JOINT_SIGNALS = ("joint_pos", "joint_vel", "joint_torque")
#: Canonical index of each policy joint for a type-major (Isaac Lab) joint order.
TYPE_MAJOR = [leg * 3 + kind for kind in range(3) for leg in range(4)]


@dataclass(frozen=True)
class AdapterTerm:
    """One block of a policy input: a signal, a scale, and whether to subtract the default."""

    signal: str
    scale: float | Sequence[float] = 1.0
    relative_to_default: bool = False


@dataclass(frozen=True)
class ObservationAdapter:
    """How to build a policy's input and read its output.

    Attributes:
        name: adapter name (recorded in the expert parameters).
        terms: blocks in order; signals are observation keys, privileged keys, or
            ``last_action`` / ``last_action_2`` (the policy's own outputs one / two steps ago).
        joint_order: canonical joint index of each policy joint (None = canonical order).
        action_scale: the policy's own action scale.
        clip_action: clip raw outputs to ±this before use.
    """

    name: str
    terms: tuple[AdapterTerm, ...]
    joint_order: tuple[int, ...] | None = None
    action_scale: float = 0.25
    clip_action: float = 100.0

    @property
    def dim(self) -> int:
        return sum(SIGNAL_WIDTHS.get(t.signal, 3) for t in self.terms)


ADAPTERS: dict[str, ObservationAdapter] = {
    "legged_gym": ObservationAdapter("legged_gym", (
        AdapterTerm("base_lin_vel", 2.0), AdapterTerm("base_ang_vel", 0.25),
        AdapterTerm("projected_gravity"), AdapterTerm("command", (2.0, 2.0, 0.25)),
        AdapterTerm("joint_pos", 1.0, True), AdapterTerm("joint_vel", 0.05),
        AdapterTerm("last_action"))),
    "isaaclab": ObservationAdapter("isaaclab", (
        AdapterTerm("base_lin_vel"), AdapterTerm("base_ang_vel"),
        AdapterTerm("projected_gravity"), AdapterTerm("command"),
        AdapterTerm("joint_pos", 1.0, True), AdapterTerm("joint_vel"),
        AdapterTerm("last_action")), joint_order=tuple(TYPE_MAJOR)),
    "groq57": ObservationAdapter("groq57", (
        AdapterTerm("joint_pos"), AdapterTerm("joint_vel"), AdapterTerm("last_action"),
        AdapterTerm("last_action_2"), AdapterTerm("projected_gravity"),
        AdapterTerm("base_ang_vel"), AdapterTerm("command"))),
}


def _load_runner(path: Path, kind: str) -> tuple[Callable[[np.ndarray], np.ndarray], int | None]:
    if kind == "onnx":
        ort = require("onnxruntime", "bc")
        try:
            session = ort.InferenceSession(str(path), providers=["CPUExecutionProvider"])
        except Exception as exc:  # noqa: BLE001 - one clear line
            raise ExpertError(f"{path}: not a loadable ONNX policy: {exc}") from exc
        inputs = session.get_inputs()
        if len(inputs) != 1:
            raise ExpertError(f"{path}: ONNX policy must have one input, has {len(inputs)}")
        name = inputs[0].name
        width = inputs[0].shape[-1] if isinstance(inputs[0].shape[-1], int) else None
        return (lambda x: np.asarray(session.run(None, {name: x})[0])), width
    torch = require("torch", "bc")
    try:
        module = torch.jit.load(str(path), map_location="cpu").eval()
    except Exception as exc:  # noqa: BLE001 - one clear line
        raise ExpertError(f"{path}: not a loadable TorchScript policy: {exc}") from exc

    def run(x: np.ndarray) -> np.ndarray:
        with torch.no_grad():
            return module(torch.from_numpy(x)).cpu().numpy()

    return run, None


class PolicyFileExpert(Expert):
    """An RL policy file (ONNX or TorchScript) acting through an :class:`ObservationAdapter`.

    Args:
        path: the policy file (``.onnx``, ``.pt``/``.ts``/``.jit``).
        robot: the robot it controls (for q_default and the action scale).
        terrain: the terrain (unused by the policy; kept for the Expert interface).
        kind: ``onnx`` or ``torchscript`` (default: from the file suffix).
        adapter: a name from :data:`ADAPTERS` or an ObservationAdapter.
    """

    def __init__(self, path: str | Path, robot: RobotSpec, terrain: Terrain | str | None = None,
                 *, kind: str | None = None, adapter: str | ObservationAdapter = "legged_gym"):
        self.path = Path(path)
        if not self.path.is_file():
            raise ExpertError(f"{self.path}: policy file not found")
        kind = kind or ("onnx" if self.path.suffix.lower() == ".onnx" else "torchscript")
        if kind not in ("onnx", "torchscript"):
            raise ExpertError(f"{self.path}: unknown policy kind '{kind}' (onnx or torchscript)")
        if isinstance(adapter, str):
            if adapter not in ADAPTERS:
                raise ExpertError(f"unknown adapter '{adapter}' (known: {', '.join(ADAPTERS)})")
            adapter = ADAPTERS[adapter]
        self.kind = kind
        self.adapter = adapter
        self.name = f"{kind}:{self.path.name}"
        self._run, width = _load_runner(self.path, kind)
        if width is not None and width != adapter.dim:
            raise ExpertError(f"{self.path}: policy expects {width} inputs, adapter"
                              f" '{adapter.name}' gives {adapter.dim}")
        order = adapter.joint_order or tuple(range(12))
        self._to_policy = np.asarray(order, dtype=np.int64)
        self._to_canonical = np.argsort(self._to_policy)
        self.reset(robot, make_terrain(terrain or "flat"))

    def describe(self) -> dict[str, Any]:
        return {"name": self.name, "kind": self.kind, "adapter": self.adapter.name,
                "action_scale": self.adapter.action_scale}

    def reset(self, robot: RobotSpec, terrain: Terrain, seed: int | None = None) -> None:
        self.robot = robot
        self.terrain = terrain
        self.q_default = np.asarray(robot.default_joint_pos, dtype=np.float64)
        self._last = np.zeros(12)
        self._last2 = np.zeros(12)

    def policy_input(self, observation: dict[str, np.ndarray],
                     privileged: dict[str, np.ndarray]) -> np.ndarray:
        """The float32 ``[1, D]`` input the adapter builds for this step."""
        parts = []
        for term in self.adapter.terms:
            if term.signal == "last_action":
                value = self._last
            elif term.signal == "last_action_2":
                value = self._last2
            elif term.signal in observation:
                value = np.asarray(observation[term.signal], dtype=np.float64)
            elif term.signal in privileged:
                value = np.asarray(privileged[term.signal], dtype=np.float64)
            else:
                raise ExpertError(f"adapter '{self.adapter.name}': signal '{term.signal}'"
                                  " is neither an observation nor a privileged signal")
            if term.relative_to_default:
                value = value - self.q_default
            if term.signal in JOINT_SIGNALS:
                value = value[self._to_policy]
            parts.append(value * np.asarray(term.scale, dtype=np.float64))
        return np.concatenate(parts).astype(np.float32)[None, :]

    def act(self, observation: dict[str, np.ndarray],
            privileged: dict[str, np.ndarray]) -> np.ndarray:
        out = np.asarray(self._run(self.policy_input(observation, privileged)),
                         dtype=np.float64).reshape(-1)
        if out.shape != (12,):
            raise ExpertError(f"{self.path}: policy returned {out.size} values, expected 12")
        out = np.clip(out, -self.adapter.clip_action, self.adapter.clip_action)
        self._last2, self._last = self._last, out
        q_offset = self.adapter.action_scale * out[self._to_canonical]
        return q_offset / float(self.robot.action_scale)
