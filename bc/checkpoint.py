"""The run directory a training writes and a :class:`~locodata.bc.deploy.policy.Policy` loads.

``RUN/`` holds:

==========================  =====================================================================
``config.json``             model and training configuration, layout, action names, dataset info
``layout.json``             the observation layout (``Layout.to_dict()``)
``stats.json``              the dataset statistics the observations are normalised with (global)
``model.safetensors``       network weights, ``loss.log_sigma``, ``obs_mean`` / ``obs_std``
``optimizer.safetensors``   Adam state (for ``--resume``)
``trainer.json``            progress: epochs done, updates, frames, seconds (written last)
``metrics.jsonl``           one line per logged epoch
``report.json``             the final report
``policy.onnx``             after ``locodata export RUN --onnx``
==========================  =====================================================================

Every file is written to a temporary name and renamed, and ``trainer.json`` is written after the
weights, each carrying the epoch, so an interrupted save is detected on resume. Before a save
replaces them, the three checkpoint files are kept as ``*.prev`` (hard links, or copies where
the filesystem has none): a resume after a save that died half-way continues from that previous
checkpoint instead of giving up.
"""

from __future__ import annotations

import json
import os
import shutil
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from locodata.errors import FormatError, LocoDataError, require
from locodata.format.features import OPTIONAL_FEATURES, REQUIRED_FEATURES
from locodata.format.files import sha256_file
from locodata.format.layouts import Layout
from locodata.format.models import FeatureSpec, ScanGrid

if TYPE_CHECKING:
    import torch

RUN_FORMAT = "locodata-bc-run"
RUN_VERSION = 1
CONFIG_NAME = "config.json"
LAYOUT_NAME = "layout.json"
STATS_NAME = "stats.json"
WEIGHTS_NAME = "model.safetensors"
OPTIMIZER_NAME = "optimizer.safetensors"
TRAINER_NAME = "trainer.json"
METRICS_NAME = "metrics.jsonl"
REPORT_NAME = "report.json"
ONNX_NAME = "policy.onnx"
#: the deployed step's state (inputs ``obs, *STATE_NAMES``; outputs ``action, next_*``)
STATE_NAMES = ("obs_hist", "gru_hist", "steps")
#: version of the deployed step's algebra, stored in exports (``policy.onnx``,
#: ``policy_native.npz``): an export of another version (or of other weights) is refused by
#: ``Policy.load``. 2: the mean is subtracted before the folded 1/std and constant inputs are
#: dropped.
STEP_FORMAT = 2
#: the files of one checkpoint (``trainer.json`` last), and the suffix of the kept previous one
CHECKPOINT_FILES = (WEIGHTS_NAME, OPTIMIZER_NAME, TRAINER_NAME)
PREVIOUS_SUFFIX = ".prev"


def keep_previous_checkpoint(run: str | os.PathLike) -> None:
    """Keep the current checkpoint files as ``*.prev`` (a later save replaces the originals)."""

    run = Path(run)
    if not all((run / n).exists() for n in CHECKPOINT_FILES):
        return
    for name in CHECKPOINT_FILES:
        prev = run / (name + PREVIOUS_SUFFIX)
        prev.unlink(missing_ok=True)
        try:
            os.link(run / name, prev)
        except OSError:
            shutil.copy2(run / name, prev)


def restore_previous_checkpoint(run: str | os.PathLike) -> None:
    """Put the kept ``*.prev`` checkpoint back in place (``trainer.json`` last)."""
    run = Path(run)
    for name in CHECKPOINT_FILES:
        _atomic_write_bytes(run / name, (run / (name + PREVIOUS_SUFFIX)).read_bytes())


def _atomic_write_bytes(path: Path, data: bytes) -> None:
    tmp = path.with_name(path.name + ".tmp")
    with open(tmp, "wb") as f:
        f.write(data)
        f.flush()
        os.fsync(f.fileno())
    os.replace(tmp, path)


def write_json(path: str | os.PathLike, obj: Any) -> None:
    """Write JSON atomically (indent 2, sorted keys off)."""
    _atomic_write_bytes(Path(path), (json.dumps(obj, indent=2, default=_json_default) + "\n")
                        .encode())


def _json_default(o: Any) -> Any:
    if isinstance(o, np.generic):
        return o.item()
    if isinstance(o, np.ndarray):
        return o.tolist()
    raise TypeError(f"not JSON serialisable: {type(o).__name__}")


def read_json(path: str | os.PathLike) -> Any:
    path = Path(path)
    try:
        return json.loads(path.read_text())
    except FileNotFoundError:
        raise LocoDataError(f"{path}: missing") from None
    except ValueError as exc:
        raise FormatError(f"{path}: not valid JSON ({exc})") from None


def save_tensors(path: str | os.PathLike, tensors: dict[str, torch.Tensor],
                 metadata: dict[str, str] | None = None) -> None:
    """safetensors file, written atomically."""
    from safetensors.torch import save  # noqa: PLC0415 - safetensors (the bc extra)

    flat = {k: v.detach().contiguous().cpu() for k, v in tensors.items()}
    _atomic_write_bytes(Path(path), save(flat, metadata=metadata))


def load_tensors(path: str | os.PathLike) -> tuple[dict[str, torch.Tensor], dict[str, str]]:
    """``(tensors, metadata)`` of a safetensors file."""
    from safetensors import safe_open  # noqa: PLC0415 - safetensors (the bc extra)

    path = Path(path)
    if not path.exists():
        raise LocoDataError(f"{path}: missing")
    try:
        with safe_open(str(path), framework="pt") as f:
            meta = f.metadata() or {}
            return {k: f.get_tensor(k) for k in f.keys()}, meta
    except Exception as exc:  # safetensors raises its own error types
        raise FormatError(f"{path}: not a readable safetensors file ({exc})") from None


def optimizer_tensors(opt: torch.optim.Optimizer, names: dict[int, str]) -> dict[str, torch.Tensor]:
    """Flatten Adam's per-parameter state as ``{param_name/key: tensor}``."""
    import torch  # noqa: PLC0415 - torch (the bc extra)

    out = {}
    for group in opt.param_groups:
        for p in group["params"]:
            for key, val in opt.state.get(p, {}).items():
                out[f"{names[id(p)]}/{key}"] = torch.as_tensor(val)
    return out


def restore_optimizer(opt: torch.optim.Optimizer, tensors: dict[str, torch.Tensor],
                      names: dict[int, str]) -> None:
    """Inverse of :func:`optimizer_tensors`."""
    for group in opt.param_groups:
        for p in group["params"]:
            prefix = names[id(p)] + "/"
            state = {k[len(prefix):]: v for k, v in tensors.items() if k.startswith(prefix)}
            if state:
                opt.state[p] = {k: v.clone() for k, v in state.items()}


def check_run_dir(run: str | os.PathLike) -> Path:
    """The run directory, or a one-line error when it is not one."""
    path = Path(run)
    if not (path / CONFIG_NAME).exists():
        raise LocoDataError(f"{path}: not a locodata training run (no {CONFIG_NAME})")
    cfg = read_json(path / CONFIG_NAME)
    if cfg.get("format") != RUN_FORMAT:
        raise FormatError(f"{path / CONFIG_NAME}: not a {RUN_FORMAT} config")
    if int(cfg.get("version", 0)) > RUN_VERSION:
        raise FormatError(f"{path / CONFIG_NAME}: run format version {cfg['version']} is newer"
                          f" than this locodata ({RUN_VERSION})")
    return path


def weights_digest(run: str | os.PathLike) -> str:
    """SHA-256 of ``RUN/model.safetensors`` (stored in exports to detect stale ones)."""

    return sha256_file(Path(run) / WEIGHTS_NAME)


def input_features(cfg: dict[str, Any]) -> dict[str, FeatureSpec]:
    """The specs of the stored features a run's layout reads, as it was trained on them (its
    config's ``features``; runs written before it was recorded: the format's standard tables).

    Example:
        >>> input_features({})["joint_pos"].width
        12
    """
    table = {**REQUIRED_FEATURES, **OPTIONAL_FEATURES}
    table.update({name: FeatureSpec(**spec) for name, spec in cfg.get("features", {}).items()})
    return table


def scan_grid(run: str | os.PathLike) -> ScanGrid | None:
    """The height-scan grid a run's policy reads (None when its layout has no scan)."""
    cfg = read_json(check_run_dir(run) / CONFIG_NAME)
    if "height_scan" not in Layout.from_dict(cfg["layout"]).features:
        return None
    return input_features(cfg)["height_scan"].grid


def load_model(run: str | os.PathLike):
    """``(model, config dict, obs_mean, obs_std)`` of a run (torch)."""
    torch = require("torch", "bc")
    from locodata.bc.training.network import GroqLoco, GroqLocoConfig  # noqa: PLC0415

    path = check_run_dir(run)
    cfg = read_json(path / CONFIG_NAME)
    weights, _ = load_tensors(path / WEIGHTS_NAME)
    model = GroqLoco(GroqLocoConfig.from_dict(cfg["model"]))
    state = {k[len("model."):]: v for k, v in weights.items() if k.startswith("model.")}
    try:
        model.load_state_dict(state)
    except RuntimeError as exc:
        first = str(exc).splitlines()[0]
        raise LocoDataError(f"{path / WEIGHTS_NAME}: weights do not fit the config ({first})"
                            ) from None
    model.eval()
    for p in model.parameters():
        p.requires_grad_(False)
    return model, cfg, weights["obs_mean"].to(torch.float32), weights["obs_std"].to(torch.float32)
