"""Run a trained policy online: raw robot signals in, action out, one control step at a time.

Example (driving an environment at 50 Hz)::

    policy = Policy.load("runs/a")    # or backend="onnx" / "numba" after `locodata export`
    policy.reset()
    obs = env.reset()
    while True:
        action = policy.step({
            "joint_pos": obs["joint_pos"],           # (12,) rad
            "joint_vel": obs["joint_vel"],           # (12,) rad/s
            "projected_gravity": obs["projected_gravity"],   # (3,)
            "base_ang_vel": obs["base_ang_vel"],     # (3,) rad/s
            "command": obs["command"],               # (3,) vx, vy, wz
        })                                           # -> (12,) (q_target - q_default) / scale
        obs = env.step(action)

The policy remembers its own previous actions (the layout's ``a_{t-1}``, ``a_{t-2}``) and both
attention histories; call :meth:`Policy.reset` at every episode start. Every array may carry a
leading ``[N]`` dimension to drive ``N`` environments at once (``Policy.load(run, num_envs=N)``;
``reset(env_ids)`` resets some of them). A ready layout vector (``[D]`` or ``[N, D]``, raw, not
normalised) is accepted instead of the dict.
"""

from __future__ import annotations

import os
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from locodata import robots
from locodata.bc import checkpoint as ck
from locodata.bc.deploy.export import OnnxRunner, check_export_current
from locodata.errors import LocoDataError, require
from locodata.format.layouts import Layout
from locodata.format.models import RobotSpec
from locodata.format.observation import ObservationBuilder

BACKENDS = ("torch", "onnx", "numba")


class Policy:
    """A trained GRoQ-LoCO policy for online control (see the module docstring).

    Use :meth:`load`; then :meth:`reset` at each episode start and :meth:`step` every control
    step. ``action_names``, ``obs_names``, ``obs_dim``, ``action_dim`` and ``layout`` describe
    the interface.
    """

    def __init__(self, run: Path, cfg: dict[str, Any], runner: Any, builder: ObservationBuilder,
                 backend: str) -> None:
        self.run, self.config, self.backend = run, cfg, backend
        self._runner, self._builder = runner, builder
        self.layout: Layout = builder.layout
        #: width of each layout term (a height scan's as the run was trained on it)
        self.term_widths: list[int] = list(builder.widths)
        self.obs_names: list[str] = list(cfg.get("obs_names", []))
        self.action_names: list[str] = list(cfg["action_names"])
        self.obs_dim, self.action_dim = builder.dim, len(self.action_names)
        self.num_envs = builder.num_envs
        # the observation is built into this buffer every step (the runner's own input, if any)
        self._vec = getattr(runner, "input_buffer", None)
        if self._vec is None:
            self._vec = np.empty((self.num_envs, self.obs_dim), np.float32)
        self._runner_checks_finite = bool(getattr(runner, "checks_finite", False))

    @classmethod
    def load(cls, run: str | os.PathLike, *, backend: str = "torch", num_envs: int = 1,
             robot: str | RobotSpec | None = None, threads: int | None = None) -> Policy:
        """Load ``RUN/`` for ``num_envs`` environments.

        Args:
            run: the run directory written by ``locodata train``.
            backend: ``torch`` (eager), ``onnx`` (onnxruntime on ``RUN/policy.onnx``; run
                ``locodata export RUN --onnx`` first) or ``numba`` (the compiled step in
                ``RUN/policy_native.npz``, one thread, no torch needed; run
                ``locodata export RUN --native`` first).
            num_envs: N, the leading dimension of batched inputs.
            robot: robot id or spec, needed only by layouts with a robot encoding or
                default-relative joints.
            threads: CPU threads for inference. None leaves torch's global setting alone and
                gives the onnxruntime session one thread (best for batch-1 control).
        """
        if backend not in BACKENDS:
            raise LocoDataError(f"unknown backend '{backend}' ({', '.join(BACKENDS)})")
        if num_envs <= 0:
            raise LocoDataError("num_envs must be positive")
        path = ck.check_run_dir(run)
        cfg = ck.read_json(path / ck.CONFIG_NAME)
        layout = Layout.from_dict(cfg["layout"])
        spec = _robot(robot)
        widths = _term_widths(layout, cfg)
        builder = ObservationBuilder(layout, widths, spec, num_envs)
        if backend == "torch":
            runner: Any = _TorchRunner(path, num_envs, threads)
        elif backend == "numba":
            from locodata.bc.deploy.native import NATIVE_NAME, NativeRunner, check_native_current  # noqa: PLC0415

            runner = NativeRunner(path / NATIVE_NAME, num_envs)
            check_native_current(path, runner.meta)
        else:

            runner = OnnxRunner(path / ck.ONNX_NAME, num_envs, threads or 1)
            check_export_current(path, runner)
        return cls(path, cfg, runner, builder, backend)

    def reset(self, env_ids: Sequence[int] | np.ndarray | None = None) -> None:
        """Start a new episode (all environments, or just ``env_ids``: indices, or a boolean
        mask over the ``num_envs`` environments)."""
        ids = None if env_ids is None else self._env_indices(env_ids)
        self._builder.reset(ids)
        self._runner.reset(ids)

    def _env_indices(self, env_ids: Sequence[int] | np.ndarray) -> np.ndarray:
        ids = np.asarray(env_ids)
        if ids.dtype == bool:
            if ids.shape != (self.num_envs,):
                raise LocoDataError(f"reset mask has shape {ids.shape}, expected"
                                    f" ({self.num_envs},)")
            return np.flatnonzero(ids)
        ids = ids.reshape(-1)
        if ids.size and (not np.issubdtype(ids.dtype, np.integer)
                         or ids.min() < -self.num_envs or ids.max() >= self.num_envs):
            raise LocoDataError(f"reset env_ids {ids.tolist()} are not indices of the"
                                f" {self.num_envs} environment(s)")
        return ids.astype(np.int64) % self.num_envs

    def step(self, obs_raw: Mapping[str, Any] | np.ndarray) -> np.ndarray:
        """One control step: the action (``[A]``, or ``[N, A]`` for batched input).

        Args:
            obs_raw: a dict of the raw signals the layout needs (``joint_pos``, ``joint_vel``,
                ``projected_gravity``, ``base_ang_vel``, ``command`` for groq57), each ``[w]`` or
                ``[N, w]``; or a raw layout vector ``[D]`` / ``[N, D]``.
        """
        if type(obs_raw) is dict or isinstance(obs_raw, Mapping):  # (an ABC check costs µs)
            first = next(iter(obs_raw.values()), None)
            batched = (first.ndim if type(first) is np.ndarray else np.ndim(first)) == 2
            vec = self._builder.build_into(obs_raw, self._vec)
        else:
            vec = np.asarray(obs_raw, np.float32)
            batched = vec.ndim == 2
            if vec.shape not in ((self.obs_dim,), (self.num_envs, self.obs_dim)) or (
                    vec.ndim == 1 and self.num_envs != 1):
                want = (self.obs_dim,) if self.num_envs == 1 else (self.num_envs, self.obs_dim)
                raise LocoDataError(f"observation vector has shape {vec.shape}, expected {want}"
                                    f" (layout '{self.layout.name}')")
            vec = vec.reshape(self.num_envs, self.obs_dim)
            self._builder.skip()
        if self._runner_checks_finite:  # the compiled step checks before it touches the state
            action = self._runner.step(vec)
            if action is None:
                self._refuse_non_finite(vec)
        else:
            if not np.isfinite(vec).all():
                self._refuse_non_finite(vec)
            action = self._runner.step(vec)
        self._builder.record_action(action)
        return action if batched else action[0]

    def record_applied(self, action: np.ndarray) -> None:
        """Record ``action`` (``[A]``, or ``[N, A]`` batched) as the action applied at the last
        step, in place of the policy's own output: the ``action`` terms of the next steps
        then read what the robot really did (noise added, or an expert's action mixed in, as
        in DART or DAgger rollouts). Call it after :meth:`step`, before the next one.

        Example:
            >>> a = policy.step(signals)                                   # doctest: +SKIP
            >>> policy.record_applied(a + np.random.normal(0, 0.1, a.shape))  # doctest: +SKIP
        """
        applied = np.asarray(action, np.float32)
        if applied.shape not in ((self.action_dim,), (self.num_envs, self.action_dim)):
            raise LocoDataError(f"applied action has shape {applied.shape}, expected"
                                f" ({self.action_dim},) or ({self.num_envs}, {self.action_dim})")
        if not np.isfinite(applied).all():
            raise LocoDataError("applied action has NaN or inf; nothing recorded")
        self._builder.replace_last_action(applied.reshape(-1, self.action_dim))

    def _refuse_non_finite(self, vec: np.ndarray) -> None:
        # a NaN would stay in the carried state for the rest of the episode
        bad = np.flatnonzero(~np.isfinite(vec).all(0))
        names = [self.obs_names[i] if i < len(self.obs_names) else str(i) for i in bad]
        raise LocoDataError(f"observation has NaN or inf in {', '.join(names[:4])}"
                            + (" ..." if len(names) > 4 else "")
                            + "; the policy did not step")


def _robot(robot: str | RobotSpec | None) -> RobotSpec | None:
    if robot is None or isinstance(robot, RobotSpec):
        return robot

    return robots.get(robot)


def _term_widths(layout: Layout, cfg: dict[str, Any]) -> list[int]:
    widths = layout.widths(ck.input_features(cfg))
    if sum(widths) != cfg["model"]["obs_dim"]:
        raise LocoDataError(f"layout '{layout.name}' is {sum(widths)} wide but the model takes"
                            f" {cfg['model']['obs_dim']}")
    return widths


class _TorchRunner:
    """Torch eager execution of :class:`~locodata.bc.deploy.step.PolicyStep` with its state."""

    def __init__(self, run: Path, num_envs: int, threads: int | None) -> None:
        torch = require("torch", "bc")

        if threads:
            torch.set_num_threads(threads)
        model, _, mean, std = ck.load_model(run)
        self.torch = torch
        from locodata.bc.deploy.step import PolicyStep  # noqa: PLC0415 - needs torch (the bc extra)

        self.step_module = PolicyStep(model, mean, std).eval()
        self.num_envs = num_envs
        self.state = list(self.step_module.initial_state(num_envs))

    def reset(self, env_ids: Any = None) -> None:
        if env_ids is None:
            self.state = list(self.step_module.initial_state(self.num_envs))
            return
        idx = self.torch.as_tensor(np.asarray(env_ids), dtype=self.torch.long)
        with self.torch.inference_mode():
            for s in self.state:
                s[idx] = 0.0

    def step(self, vec: np.ndarray) -> np.ndarray:
        with self.torch.inference_mode():
            out = self.step_module(self.torch.from_numpy(vec), *self.state)
        self.state = list(out[1:])
        return out[0].numpy()
