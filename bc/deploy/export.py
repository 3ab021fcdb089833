"""Export a trained policy to a single-step ONNX graph, and run it with onnxruntime.

The graph is :class:`~locodata.bc.deploy.step.PolicyStep`: inputs ``obs`` (the raw layout vector,
``[N, D]``) and the state ``obs_hist, gru_hist, steps`` (shapes in :mod:`locodata.bc.deploy.step`);
outputs ``action [N, A]`` and the next state ``next_obs_hist``, ``next_gru_hist``,
``next_steps``. Zeros are the episode-start state. The model's layout, observation/action names and
configuration are stored as metadata properties (``locodata_*``).

Example:
    >>> path = export_onnx("runs/a")                          # doctest: +SKIP
    >>> policy = Policy.load("runs/a", backend="onnx")        # doctest: +SKIP
"""

from __future__ import annotations

import json
import os
import warnings
from pathlib import Path
from typing import Any

import numpy as np

from locodata.bc import checkpoint as ck
from locodata.bc.checkpoint import STATE_NAMES, STEP_FORMAT, load_model, weights_digest
from locodata.errors import LocoDataError, require

OPSET = 17
INPUT_NAMES = ["obs", *STATE_NAMES]
OUTPUT_NAMES = ["action", *[f"next_{n}" for n in STATE_NAMES]]


def export_onnx(run: str | os.PathLike, path: str | os.PathLike | None = None, *,
                verify_steps: int = 50) -> Path:
    """Write ``RUN/policy.onnx`` (or ``path``) and check it against torch.

    Args:
        run: the training run directory.
        path: output file (default ``RUN/policy.onnx``).
        verify_steps: roll both out this many steps on random inputs and require agreement to
            1e-4 (0 skips the check).

    Returns:
        The written path.
    """
    torch = require("torch", "bc")
    onnx = require("onnx", "bc")

    run = ck.check_run_dir(run)
    out = Path(path) if path is not None else run / ck.ONNX_NAME
    model, cfg, mean, std = load_model(run)
    from locodata.bc.deploy.step import PolicyStep  # noqa: PLC0415 - needs torch (the bc extra)

    step = PolicyStep(model, mean, std).eval()
    state = step.initial_state(1)
    obs = mean[None].clone()
    tmp = out.with_name(out.name + ".tmp")
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # the TorchScript exporter's deprecation notice
        torch.onnx.export(
            step, (obs, *state), str(tmp), dynamo=False, opset_version=OPSET,
            input_names=INPUT_NAMES, output_names=OUTPUT_NAMES,
            dynamic_axes={n: {0: "N"} for n in INPUT_NAMES + OUTPUT_NAMES},
        )
    graph = onnx.load(str(tmp))
    meta = {
        "locodata_layout": json.dumps(cfg["layout"]),
        "locodata_obs_names": json.dumps(cfg.get("obs_names", [])),
        "locodata_action_names": json.dumps(cfg["action_names"]),
        "locodata_model": json.dumps(cfg["model"]),
        "locodata_state": json.dumps(STATE_NAMES),
        "locodata_step_format": str(STEP_FORMAT),
        "locodata_weights_sha256": weights_digest(run),
    }
    for k, v in meta.items():
        graph.metadata_props.add(key=k, value=v)
    try:
        onnx.checker.check_model(graph)
        onnx.save(graph, str(tmp))
        if verify_steps:  # checked before it replaces a previous (good) export
            err = compare_rollout(step, tmp, verify_steps)
            if not err <= 1e-4:  # a NaN (actions that are not numbers) fails too
                raise LocoDataError(f"{out}: onnxruntime disagrees with torch by {err:.2e};"
                                    " nothing written")
        os.replace(tmp, out)
    finally:
        tmp.unlink(missing_ok=True)
    return out


def check_export_current(run: str | os.PathLike, runner: OnnxRunner) -> None:
    """Refuse a run's graph exported by another step version or from other weights.

    Raises:
        LocoDataError: with the command that re-exports it.
    """
    meta = runner.session.get_modelmeta().custom_metadata_map
    path = Path(run) / ck.ONNX_NAME
    fix = f"re-export it: locodata export {run} --onnx"
    got = meta.get("locodata_step_format")
    if got != str(STEP_FORMAT):
        raise LocoDataError(f"{path}: exported by an older locodata (step format {got or 1},"
                            f" current {STEP_FORMAT}); {fix}")
    if meta.get("locodata_weights_sha256") != weights_digest(run):
        raise LocoDataError(f"{path}: exported from other weights than {run}/{ck.WEIGHTS_NAME};"
                            f" {fix}")


def _session(path: Path, threads: int | None):
    ort = require("onnxruntime", "bc")
    if not Path(path).exists():
        raise LocoDataError(f"{path}: missing; run `locodata export {Path(path).parent} --onnx`")
    so = ort.SessionOptions()
    if threads:
        so.intra_op_num_threads = threads
        so.inter_op_num_threads = 1
    so.execution_mode = ort.ExecutionMode.ORT_SEQUENTIAL
    so.graph_optimization_level = ort.GraphOptimizationLevel.ORT_ENABLE_ALL
    so.log_severity_level = 3
    return ort.InferenceSession(str(path), so, providers=["CPUExecutionProvider"])


class OnnxRunner:
    """onnxruntime execution of the exported step with its state (numpy in, numpy out).

    The state lives in two preallocated sets of arrays bound to the session (``IOBinding``):
    each step reads one set and writes the other, so a step copies nothing through Python but the
    observation in and the action out. The state names and dtypes are read from the graph's
    inputs (every input but ``obs``; outputs ``next_<name>``), so graphs exported by earlier
    versions run too.
    """

    def __init__(self, path: str | os.PathLike, num_envs: int = 1,
                 threads: int | None = 1) -> None:
        ort = require("onnxruntime", "bc")
        self.session = _session(Path(path), threads)
        inputs = {i.name: i for i in self.session.get_inputs()}
        outputs = {o.name for o in self.session.get_outputs()}
        self.state_names = [n for n in inputs if n != "obs"]
        missing = [n for n in ["obs", "action", *[f"next_{s}" for s in self.state_names]]
                   if n not in inputs and n not in outputs]
        if missing or not self.state_names:
            what = missing[0] if missing else "state inputs"
            raise LocoDataError(f"{path}: not a locodata policy graph (no {what})")
        self.num_envs = num_envs
        obs_dim = inputs["obs"].shape[-1]
        self._obs = np.zeros((num_envs, obs_dim), np.float32)
        sets = []
        for _ in range(2):
            sets.append({n: np.zeros([num_envs, *inputs[n].shape[1:]],
                                     np.int64 if "int64" in inputs[n].type else np.float32)
                         for n in self.state_names})
        action_dim = next(o for o in self.session.get_outputs() if o.name == "action").shape[-1]
        self._action = np.zeros((num_envs, action_dim), np.float32)
        value = ort.OrtValue.ortvalue_from_numpy
        obs_v, act_v = value(self._obs), value(self._action)
        self._values = [obs_v, act_v]  # keep every bound value alive
        self._bindings = []
        for src, dst in ((sets[0], sets[1]), (sets[1], sets[0])):
            io = self.session.io_binding()
            io.bind_ortvalue_input("obs", obs_v)
            io.bind_ortvalue_output("action", act_v)
            for n in self.state_names:
                vin, vout = value(src[n]), value(dst[n])
                self._values += [vin, vout]
                io.bind_ortvalue_input(n, vin)
                io.bind_ortvalue_output(f"next_{n}", vout)
            self._bindings.append(io)
        self._sets = sets
        self._turn = 0  # the binding that reads sets[_turn]

    @property
    def state(self) -> dict[str, np.ndarray]:
        """The current state (the arrays the next step reads)."""
        return self._sets[self._turn]

    def reset(self, env_ids: Any = None) -> None:
        rows = slice(None) if env_ids is None else np.asarray(env_ids)
        for v in self.state.values():
            v[rows] = 0

    def step(self, vec: np.ndarray) -> np.ndarray:
        self._obs[...] = vec
        self.session.run_with_iobinding(self._bindings[self._turn])
        self._turn ^= 1
        return self._action.copy()


def compare_rollout(step: Any, path: str | os.PathLike, steps: int, *, seed: int = 0,
                    num_envs: int = 2) -> float:
    """Largest action difference between torch ``step`` and the ONNX file over a rollout."""
    return rollout_difference(step, OnnxRunner(path, num_envs=num_envs, threads=1), steps,
                              seed=seed)


def rollout_difference(step: Any, runner: Any, steps: int, *, seed: int = 0) -> float:
    """Largest action difference between torch ``step`` and a runner (``reset``/``step``) over
    a rollout on random raw observations around the data's statistics (NaN if the runner
    refuses a step)."""
    import torch  # noqa: PLC0415 - torch (the bc extra)

    rng = np.random.default_rng(seed)
    num_envs = runner.num_envs
    state = step.initial_state(num_envs)
    mean, std = step.obs_mean.numpy(), step.obs_std.numpy()
    worst = 0.0
    for _ in range(steps):
        vec = (mean + std * rng.standard_normal((num_envs, len(mean)))).astype(np.float32)
        with torch.inference_mode():
            out = step(torch.from_numpy(vec), *state)
        state = out[1:]
        got = runner.step(vec)
        if got is None:
            return float("nan")
        worst = max(worst, float(np.abs(out[0].numpy() - got).max()))
    return worst
