"""GRoQ-LoCO behaviour cloning on locodata datasets (``pip install 'locodata[bc]'``).

- :class:`GroqLoco` / :class:`GroqLocoConfig`: the network (chunk-parallel training forward).
- :class:`ReferenceRunner`: the plain step-by-step forward the fast paths are tested against.
- :class:`AdaptiveLoss`: the paper's loss with learnable per-dimension ``log σ``.
- :class:`TrainConfig`, :func:`train`: the paper's training procedure; writes a run directory.
- :class:`Policy`: ``Policy.load(RUN)`` -> ``reset()`` / ``step(obs_raw) -> action``.
- :func:`export_onnx`: a single-step ONNX graph with explicit state.
- :func:`export_native`: the weights of the compiled (numba) step, ``backend="numba"``.

Example:
    >>> from locodata.bc import Policy, TrainConfig, train        # doctest: +SKIP
    >>> train(TrainConfig(data="pool/", out="runs/a", steps=500))  # doctest: +SKIP
    >>> policy = Policy.load("runs/a"); policy.reset()              # doctest: +SKIP
    >>> action = policy.step(signals)                               # doctest: +SKIP
"""

from __future__ import annotations

from locodata.errors import require

require("torch", "bc")

from locodata.bc.export import OnnxRunner, export_onnx  # noqa: E402
from locodata.bc.loss import AdaptiveLoss  # noqa: E402
from locodata.bc.model import ChunkState, GroqLoco, GroqLocoConfig  # noqa: E402
from locodata.bc.native import NativeRunner, export_native  # noqa: E402
from locodata.bc.policy import ObservationBuilder, Policy, load_model  # noqa: E402
from locodata.bc.reference import ReferenceRunner  # noqa: E402
from locodata.bc.step import PolicyStep  # noqa: E402
from locodata.bc.train import TrainConfig, Trainer, TrainReport, train  # noqa: E402

__all__ = [
    "AdaptiveLoss",
    "ChunkState",
    "GroqLoco",
    "GroqLocoConfig",
    "NativeRunner",
    "ObservationBuilder",
    "OnnxRunner",
    "Policy",
    "PolicyStep",
    "ReferenceRunner",
    "TrainConfig",
    "TrainReport",
    "Trainer",
    "export_native",
    "export_onnx",
    "load_model",
    "train",
]
