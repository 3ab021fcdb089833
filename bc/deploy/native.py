"""Export a trained policy as a compiled (numba) step, and run it without torch or onnxruntime.

``locodata export RUN --native`` writes ``RUN/policy_native.npz``: the step's weights (those of
:class:`~locodata.bc.deploy.step.PolicyStep`, attention kept unfolded) in one float32 vector plus
the model's metadata.
:class:`NativeRunner` (``Policy.load(RUN, backend="numba")``) runs all environments' step in
one compiled call (:mod:`locodata.bc.deploy.native_kernel`) with ring-buffer histories, so a batch-1
step pays one Python call and no per-operation overhead. It needs only numpy and numba.

Example:
    >>> export_native("runs/a")                               # doctest: +SKIP
    >>> policy = Policy.load("runs/a", backend="numba")       # doctest: +SKIP
"""

from __future__ import annotations

import json
import os
from pathlib import Path
from typing import Any

import numpy as np

from locodata.bc import checkpoint as ck
from locodata.bc.checkpoint import STEP_FORMAT, load_model, weights_digest
from locodata.bc.deploy.export import rollout_difference
from locodata.bc.deploy.native_kernel import ARRAYS, N_DIMS, step_kernel, work_size
from locodata.errors import LocoDataError, require


def expected_sizes(dims: Any) -> list[int]:
    """Sizes of the arrays in ``params`` (:data:`ARRAYS`, then the head's weights and biases)
    for ``dims``; raises ``ValueError`` for dims no model has."""
    D, E, G, W, ho, hg, n_head = (int(v) for v in dims[:N_DIMS])
    if len(dims) != N_DIMS + 2 * n_head or min(D, E, G, W, ho, hg, n_head) <= 0 or E % ho \
            or G % hg:
        raise ValueError(f"dims {list(map(int, dims))} describe no model")
    fixed = {"obs_shift": D, "w_enc": D * E, "b_enc": E, "ln_w": E, "ln_b": E, "ln_eps": 1,
             "w_gru_x": 2 * E * 3 * G, "b_gru_x": 3 * G, "w_gru_h": G * 3 * G, "b_gru_h": 3 * G}
    for p, d in (("oa", E), ("ga", G)):
        fixed.update({f"{p}_w_q": d * d, f"{p}_b_q": d, f"{p}_k": d * d, f"{p}_v": d * d,
                      f"{p}_w_o": d * d, f"{p}_b_o": d, f"{p}_pe": W * d})
    sizes = [fixed[name] for name in ARRAYS]
    n_in = E + 2 * G
    for layer in range(n_head):
        got_in, n_out = int(dims[N_DIMS + 2 * layer]), int(dims[N_DIMS + 2 * layer + 1])
        if got_in != n_in or n_out <= 0:
            raise ValueError(f"head layer {layer} is {got_in} x {n_out}, expected {n_in} inputs")
        sizes += [n_in * n_out, n_out]
        n_in = n_out
    return sizes


def starts_of(sizes: list[int]) -> np.ndarray:
    """Offsets (``offs``) of arrays of these sizes laid end to end in ``params``."""
    return np.concatenate([[0], np.cumsum(sizes)[:-1]]).astype(np.int64)


NATIVE_NAME = "policy_native.npz"
#: version of the file's layout (``params``/``offs``/``dims``); another version is refused
NATIVE_FORMAT = 1


def step_arrays(model: Any, step: Any) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``(params, offs, dims)`` for the kernel from a model and its
    :class:`~locodata.bc.deploy.step.PolicyStep` (encoder, GRU and head are taken from the step, the
    attention projections from the model)."""
    import torch  # noqa: PLC0415 - torch (the bc extra)

    def np32(t) -> np.ndarray:
        return np.ascontiguousarray(t.detach().cpu().numpy(), np.float32)

    fixed = {"obs_shift": step.obs_shift, "w_enc": step.w_enc, "b_enc": step.b_enc,
             "ln_w": step.ln_w, "ln_b": step.ln_b, **_gru_parts(step)}
    with torch.no_grad():
        for prefix, att, pe in (("oa", model.obs_attention, model.pe_obs),
                                ("ga", model.gru_attention, model.pe_gru)):
            fixed.update({f"{prefix}_{k}": v for k, v in _attention_parts(att, pe).items()})
    parts = [np.array([step.ln_eps], np.float32) if name == "ln_eps" else np32(fixed[name])
             for name in ARRAYS]
    dims = [step.obs_shift.shape[0], step.emb_dim, step.gru_hidden, step.window,
            model.obs_attention.heads, model.gru_attention.heads, len(step.head_w)]
    for w, b in zip(step.head_w, step.head_b, strict=True):
        parts += [np32(w), np32(b)]
        dims += list(w.shape)
    params = np.concatenate([p.reshape(-1) for p in parts]).astype(np.float32)
    return params, starts_of([p.size for p in parts]), np.asarray(dims, np.int64)


def _attention_parts(att: Any, pe: Any) -> dict[str, Any]:
    """One block's projections, laid out for the kernel's ``x @ w`` products.

    ``pe`` is indexed by age (row 0: the newest entry, whose PE the query bias takes).
    """
    nh, hd, d = att.heads, att.head_dim, att.dim
    return {"w_q": att.q_proj.weight.T,
            "b_q": att.q_proj.weight @ pe[0] + att.q_proj.bias,
            "k": att.k_proj.weight.view(nh, hd, d) / hd ** 0.5,
            "v": att.v_proj.weight.view(nh, hd, d).transpose(1, 2),
            "w_o": att.out_proj.weight.T,
            "b_o": att.out_proj.bias + att.out_proj.weight @ att.v_proj.bias,
            "pe": pe}


def _gru_parts(step: Any) -> dict[str, Any]:
    """The step's one-matmul GRU (``[x; h] -> [r+z pre-activations, n_x, n_h]``, zero blocks
    included) split back into torch's ``x -> [r, z, n]`` and ``h -> [r, z, n]`` (no zeros)."""
    import torch  # noqa: PLC0415 - torch (the bc extra)

    G = step.gru_hidden
    X = step.w_gru.shape[0] - G
    w, b = step.w_gru, step.b_gru
    zeros = torch.zeros(2 * G)
    return {"w_gru_x": w[:X, :3 * G], "b_gru_x": b[:3 * G],
            "w_gru_h": torch.cat([w[X:, :2 * G], w[X:, 3 * G:]], 1),
            "b_gru_h": torch.cat([zeros, b[3 * G:]])}


def export_native(run: str | os.PathLike, path: str | os.PathLike | None = None, *,
                  verify_steps: int = 50) -> Path:
    """Write ``RUN/policy_native.npz`` (or ``path``) and check it against torch.

    Args:
        run: the training run directory.
        path: output file (default ``RUN/policy_native.npz``).
        verify_steps: roll both out this many steps on random inputs and require agreement to
            1e-4 (0 skips the check).

    Returns:
        The written path.
    """
    require("torch", "bc")

    run = ck.check_run_dir(run)
    out = Path(path) if path is not None else run / NATIVE_NAME
    model, cfg, mean, std = load_model(run)
    from locodata.bc.deploy.step import PolicyStep  # noqa: PLC0415 - needs torch (the bc extra)

    step = PolicyStep(model, mean, std).eval()
    params, offs, dims = step_arrays(model, step)
    meta = {"format": NATIVE_FORMAT, "step_format": STEP_FORMAT,
            "weights_sha256": weights_digest(run), "layout": cfg["layout"],
            "obs_names": cfg.get("obs_names", []), "action_names": cfg["action_names"],
            "model": cfg["model"]}
    tmp = out.with_name(out.name + ".tmp.npz")
    try:
        np.savez(tmp, params=params, offs=offs, dims=dims, meta=np.array(json.dumps(meta)))
        if verify_steps:  # checked before it replaces a previous (good) export
            err = compare_rollout(step, tmp, verify_steps)
            if not err <= 1e-4:
                raise LocoDataError(f"{out}: the compiled step disagrees with torch by"
                                    f" {err:.2e}; nothing written")
        os.replace(tmp, out)
    finally:
        tmp.unlink(missing_ok=True)
    return out


def read_native(path: str | os.PathLike) -> dict[str, Any]:
    """The arrays and metadata of a ``policy_native.npz`` (``params, offs, dims, meta``)."""
    path = Path(path)
    if not path.exists():
        raise LocoDataError(f"{path}: missing; run `locodata export {path.parent} --native`")
    try:
        with np.load(path, allow_pickle=False) as f:
            out = {k: f[k] for k in ("params", "offs", "dims")}
            out["meta"] = json.loads(str(f["meta"]))
        sizes = expected_sizes(out["dims"])
        starts = starts_of(sizes)
        if out["params"].dtype != np.float32 or out["params"].size != sum(sizes) or \
                out["offs"].shape != starts.shape or (out["offs"] != starts).any():
            raise ValueError("array sizes do not match its dims")
    except (KeyError, ValueError, OSError) as exc:
        raise LocoDataError(f"{path}: not a locodata compiled policy ({exc})") from None
    if out["meta"].get("format") != NATIVE_FORMAT:
        raise LocoDataError(f"{path}: compiled-policy format {out['meta'].get('format')}, this"
                            f" locodata reads {NATIVE_FORMAT}; re-export it: locodata export"
                            f" {path.parent} --native")
    return out


def check_native_current(run: str | os.PathLike, meta: dict[str, Any]) -> None:
    """Refuse a compiled step exported by another step version or from other weights."""
    fix = f"re-export it: locodata export {run} --native"
    path = Path(run) / NATIVE_NAME
    if meta.get("step_format") != STEP_FORMAT:
        raise LocoDataError(f"{path}: exported by another locodata (step format"
                            f" {meta.get('step_format')}, current {STEP_FORMAT}); {fix}")
    if meta.get("weights_sha256") != weights_digest(run):
        raise LocoDataError(f"{path}: exported from other weights than {run}/{ck.WEIGHTS_NAME};"
                            f" {fix}")


class NativeRunner:
    """The compiled step with its state (numpy in, numpy out), for ``num_envs`` rows.

    State: ``obs_hist [N, W, E]`` and ``gru_hist [N, W, G]`` ring buffers and ``count [N]``
    (steps since the episode start); a zero count is the episode start. :meth:`step` returns
    None, and steps nothing, for an observation with a NaN or inf (``checks_finite``).
    """

    checks_finite = True

    def __init__(self, path: str | os.PathLike, num_envs: int = 1) -> None:
        require("numba", "bc")

        f = read_native(path)
        self.meta = f["meta"]
        self.params = np.ascontiguousarray(f["params"], np.float32)
        self.offs = np.ascontiguousarray(f["offs"], np.int64)
        self.dims = np.ascontiguousarray(f["dims"], np.int64)
        D, E, G, W = (int(v) for v in self.dims[:4])
        n_head = int(self.dims[6])
        self.obs_dim = D
        self.action_dim = int(self.dims[N_DIMS + 2 * n_head - 1])
        self.num_envs = num_envs
        self.obs_hist = np.zeros((num_envs, W, E), np.float32)
        self.gru_hist = np.zeros((num_envs, W, G), np.float32)
        self.count = np.zeros(num_envs, np.int64)
        self._obs = np.zeros((num_envs, D), np.float32)
        self._action = np.zeros((num_envs, self.action_dim), np.float32)
        self._work = np.zeros(work_size(self.dims), np.float32)
        self._kernel = step_kernel
        self.step(self._obs.copy())  # compile (or load the cache) now, not in the first step
        self.reset()

    def reset(self, env_ids: Any = None) -> None:
        rows = slice(None) if env_ids is None else np.asarray(env_ids)
        self.count[rows] = 0
        self.obs_hist[rows] = 0.0
        self.gru_hist[rows] = 0.0

    @property
    def input_buffer(self) -> np.ndarray:
        """The ``[N, D]`` array :meth:`step` reads; passing it itself skips a copy."""
        return self._obs

    def step(self, vec: np.ndarray) -> np.ndarray | None:
        if vec is not self._obs:
            self._obs[...] = vec
        if not self._kernel(self._obs, self.params, self.offs, self.dims, self.obs_hist,
                            self.gru_hist, self.count, self._action, self._work):
            return None
        return self._action.copy()


def compare_rollout(step: Any, path: str | os.PathLike, steps: int, *, seed: int = 0,
                    num_envs: int = 2) -> float:
    """Largest action difference between torch ``step`` and the compiled file over a rollout."""

    return rollout_difference(step, NativeRunner(path, num_envs=num_envs), steps, seed=seed)
