"""GRoQ-LoCO behaviour cloning on locodata datasets (``pip install 'locodata[bc]'``).

- :class:`GroqLoco` / :class:`GroqLocoConfig`: the network (chunk-parallel training forward).
- :class:`ReferenceRunner`: the plain step-by-step forward the fast paths are tested against.
- :class:`AdaptiveLoss`: the paper's loss with learnable per-dimension ``log σ``.
- :class:`TrainConfig`, :func:`train`: the paper's training procedure; writes a run directory.
- :class:`Policy`: ``Policy.load(RUN)`` -> ``reset()`` / ``step(obs_raw) -> action``.
- :func:`export_onnx`: a single-step ONNX graph with explicit state.
- :func:`export_native`: the weights of the compiled (numba) step, ``backend="numba"``.

Training needs torch (``pip install 'locodata[bc]'``); running an exported policy with
``backend="onnx"`` (onnxruntime) or ``backend="numba"`` does not import it.

Example:
    >>> from locodata.bc import Policy, TrainConfig, train        # doctest: +SKIP
    >>> train(TrainConfig(data="pool/", out="runs/a", steps=500))  # doctest: +SKIP
    >>> policy = Policy.load("runs/a"); policy.reset()              # doctest: +SKIP
    >>> action = policy.step(signals)                               # doctest: +SKIP
"""

from __future__ import annotations

import importlib
from typing import Any

from locodata.errors import MissingExtraError, require

# name -> (module, needs torch)
_EXPORTS: dict[str, tuple[str, bool]] = {
    "AdaptiveLoss": ("locodata.bc.training.loss", True),
    "ChunkState": ("locodata.bc.training.network", True),
    "GroqLoco": ("locodata.bc.training.network", True),
    "GroqLocoConfig": ("locodata.bc.training.network", True),
    "NativeRunner": ("locodata.bc.deploy.native", False),
    "ObservationBuilder": ("locodata.format.observation", False),
    "OnnxRunner": ("locodata.bc.deploy.export", False),
    "Policy": ("locodata.bc.deploy.policy", False),
    "PolicyStep": ("locodata.bc.deploy.step", True),
    "ReferenceRunner": ("locodata.bc.training.reference", True),
    "TrainConfig": ("locodata.bc.training.config", True),
    "TrainReport": ("locodata.bc.training.trainer", True),
    "Trainer": ("locodata.bc.training.trainer", True),
    "export_native": ("locodata.bc.deploy.native", False),
    "export_onnx": ("locodata.bc.deploy.export", False),
    "load_model": ("locodata.bc.checkpoint", False),
    "train": ("locodata.bc.training.trainer", True),
}

__all__ = sorted(_EXPORTS)

try:
    require("torch", "bc")
    HAS_TORCH = True
except MissingExtraError:  # a deployment-only install: exported policies still run
    HAS_TORCH = False

if HAS_TORCH:
    # bound eagerly, so that e.g. ``train`` is the function, not the submodule of that name
    for _name, (_module, _) in _EXPORTS.items():
        globals()[_name] = getattr(importlib.import_module(_module), _name)
else:
    def __getattr__(name: str) -> Any:
        try:
            module, needs_torch = _EXPORTS[name]
        except KeyError:
            raise AttributeError(f"module 'locodata.bc' has no attribute '{name}'") from None
        if needs_torch:
            require("torch", "bc")  # raises, naming the extra to install
        value = getattr(importlib.import_module(module), name)
        globals()[name] = value
        return value
