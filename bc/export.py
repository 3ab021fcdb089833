"""Export a trained policy to a single-step ONNX graph, and run it with onnxruntime.

The graph is :class:`~locodata.bc.step.PolicyStep`: inputs ``obs`` (the raw layout vector,
``[N, D]``) and the state ``obs_k, obs_v, gru_k, gru_v, steps, h`` (shapes in
:mod:`locodata.bc.step`); outputs ``action [N, A]`` and the next state ``next_obs_k``, ...,
``next_h``. Zeros are the episode-start state. The model's layout, observation/action names and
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
from locodata.bc.step import STATE_NAMES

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
    from locodata.bc.policy import load_model
    from locodata.bc.step import PolicyStep

    run = ck.check_run_dir(run)
    out = Path(path) if path is not None else run / ck.ONNX_NAME
    model, cfg, mean, std = load_model(run)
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
    }
    for k, v in meta.items():
        graph.metadata_props.add(key=k, value=v)
    onnx.checker.check_model(graph)
    onnx.save(graph, str(tmp))
    os.replace(tmp, out)
    if verify_steps:
        err = compare_rollout(step, out, verify_steps)
        if err > 1e-4:
            raise LocoDataError(f"{out}: onnxruntime disagrees with torch by {err:.2e}")
    return out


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
    return ort.InferenceSession(str(path), so, providers=["CPUExecutionProvider"])


class OnnxRunner:
    """onnxruntime execution of the exported step with its state (numpy in, numpy out)."""

    def __init__(self, path: str | os.PathLike, num_envs: int = 1,
                 threads: int | None = 1) -> None:
        self.session = _session(Path(path), threads)
        shapes = {i.name: i.shape for i in self.session.get_inputs()}
        missing = [n for n in INPUT_NAMES if n not in shapes]
        if missing:
            raise LocoDataError(f"{path}: not a locodata policy graph (no input {missing[0]})")
        self.num_envs = num_envs
        self.shapes = {n: [num_envs, *shapes[n][1:]] for n in STATE_NAMES}
        self.reset()

    def reset(self, env_ids: Any = None) -> None:
        if env_ids is None:
            self.state = {n: np.zeros(s, np.float32) for n, s in self.shapes.items()}
            return
        for v in self.state.values():
            v[np.asarray(env_ids)] = 0.0

    def step(self, vec: np.ndarray) -> np.ndarray:
        out = self.session.run(OUTPUT_NAMES, {"obs": vec, **self.state})
        self.state = dict(zip(STATE_NAMES, out[1:], strict=True))
        return out[0]


def compare_rollout(step: Any, path: str | os.PathLike, steps: int, *, seed: int = 0,
                    num_envs: int = 2) -> float:
    """Largest action difference between torch ``step`` and the ONNX file over a rollout."""
    import torch

    rng = np.random.default_rng(seed)
    runner = OnnxRunner(path, num_envs=num_envs, threads=1)
    state = step.initial_state(num_envs)
    mean, std = step.obs_mean.numpy(), step.obs_std.numpy()
    worst = 0.0
    for _ in range(steps):
        vec = (mean + std * rng.standard_normal((num_envs, len(mean)))).astype(np.float32)
        with torch.inference_mode():
            out = step(torch.from_numpy(vec), *state)
        state = out[1:]
        worst = max(worst, float(np.abs(out[0].numpy() - runner.step(vec)).max()))
    return worst
