"""Data-parallel training across processes (``torchrun``, gloo on CPU, NCCL on GPU).

Every process ("rank") of a job of ``world_size`` ranks:

- trains from its own disjoint share of the episodes (``Loader(rank=, world_size=)``), sampling
  ``rank_batch_size(batch, rank, world_size)`` of the ``batch`` episodes of each epoch, so
  ``batch`` means the same (episodes per update, the *global* batch) for any number of ranks;
- takes the same number of updates per epoch (the longest episode over all ranks decides);
- before every update, all-reduces its gradients in one flat buffer **weighted by its share of
  the chunk's valid frames**: the loss is a masked mean over frames, so the averaged gradient is
  exactly the gradient of the single-process loss on the union of the ranks' rows (the global
  batch, :func:`global_batch`), up to float summation order, whatever the ranks' frame counts.

This is data parallelism with an explicit all-reduce rather than the
``torch.nn.parallel.DistributedDataParallel`` wrapper: a rank whose episodes have all ended
takes part in a chunk's update without running the model, which the wrapper's backward hooks do
not allow, and the average must be weighted by frames, not by ranks.

Example (what ``locodata train`` does under ``torchrun``):
    >>> ctx = init_distributed()                                            # doctest: +SKIP
    >>> cfg = TrainConfig(data="pool/", out="runs/a", rank=ctx.rank,
    ...                   world_size=ctx.world_size, device=ctx.device)     # doctest: +SKIP
    >>> Trainer(cfg).fit(); shutdown()                                      # doctest: +SKIP
"""

from __future__ import annotations

import dataclasses
import os
from collections.abc import Sequence
from dataclasses import dataclass
from datetime import timedelta
from typing import TYPE_CHECKING, Any

import numpy as np
import torch

from locodata.dataset.batch import Batch
from locodata.dataset.loader import Loader
from locodata.errors import LocoDataError

if TYPE_CHECKING:
    from locodata.bc.training.epoch import EpochBatch
    from locodata.dataset.batch import Batch
    from locodata.dataset.loader import Loader

TORCHRUN_VARIABLES = ("RANK", "WORLD_SIZE", "LOCAL_RANK", "MASTER_ADDR", "MASTER_PORT")
BACKENDS = ("auto", "gloo", "nccl")


@dataclass(frozen=True)
class DistContext:
    """Where this process stands in a distributed job."""

    rank: int
    world_size: int
    local_rank: int
    backend: str
    device: str


def launched_by_torchrun() -> bool:
    """True when the environment names a process group (``torchrun`` sets these variables)."""
    return all(v in os.environ for v in ("RANK", "WORLD_SIZE"))


def resolve_device(device: str, local_rank: int = 0) -> str:
    """``auto`` -> ``cuda:<local_rank>`` when CUDA is available, else ``cpu``; ``cuda`` ->
    ``cuda:<local_rank>``; anything else is returned as torch understands it."""
    if device == "auto":
        device = "cuda" if torch.cuda.is_available() else "cpu"
    if device == "cuda":
        device = f"cuda:{local_rank}"
    try:
        dev = torch.device(device)
    except RuntimeError:
        raise LocoDataError(f"unknown device '{device}' (cpu, cuda, cuda:N, auto)") from None
    if dev.type == "cuda" and not torch.cuda.is_available():
        raise LocoDataError(f"device '{device}': CUDA is not available on this machine")
    return str(dev)


def init_distributed(backend: str = "auto", device: str = "cpu",
                     timeout_s: float = 1800.0) -> DistContext:
    """Join the process group the environment describes (``torchrun``'s variables).

    Args:
        backend: ``gloo``, ``nccl`` or ``auto`` (NCCL for a CUDA device, gloo otherwise).
        device: ``cpu``, ``cuda`` (this rank's ``LOCAL_RANK`` GPU) or ``auto``.
        timeout_s: collective timeout.

    Raises:
        LocoDataError: variables missing, NCCL without a GPU, or an unknown backend.
    """
    import torch.distributed as dist  # noqa: PLC0415 - torch (the bc extra)

    if backend not in BACKENDS:
        raise LocoDataError(f"unknown distributed backend '{backend}' ({', '.join(BACKENDS)})")
    missing = [v for v in TORCHRUN_VARIABLES if v not in os.environ]
    if missing:
        raise LocoDataError(f"distributed training needs the variables {', '.join(missing)}"
                            " (launch with torchrun)")
    if not dist.is_available():
        raise LocoDataError("this torch build has no torch.distributed")
    rank, world = int(os.environ["RANK"]), int(os.environ["WORLD_SIZE"])
    local_rank = int(os.environ["LOCAL_RANK"])
    device = resolve_device(device, local_rank)
    is_cuda = device.startswith("cuda")
    if backend == "auto":
        backend = "nccl" if is_cuda else "gloo"
    if backend == "nccl" and not is_cuda:
        raise LocoDataError("backend nccl needs a CUDA device (--device cuda); use gloo on CPU")
    if is_cuda:
        torch.cuda.set_device(torch.device(device))
    if not dist.is_initialized():
        dist.init_process_group(backend, timeout=timedelta(seconds=timeout_s))
    return DistContext(rank, world, local_rank, dist.get_backend(), device)


def shutdown(wait_for_peers: bool = False) -> None:
    """Leave the process group (no-op when none is initialised).

    Args:
        wait_for_peers: meet every rank at a barrier first (after a run that succeeded on this
            rank). A rank that tore its gloo group down while rank 0 was still writing the run
            aborted in native code ("terminate called without an active exception", SIGABRT;
            seen in the torchrun test, rarely); after a failure there is nobody to wait for.
    """
    import torch.distributed as dist  # noqa: PLC0415 - torch (the bc extra)

    if dist.is_available() and dist.is_initialized():
        if wait_for_peers:
            dist.barrier()
        dist.destroy_process_group()


def rank_batch_size(batch: int, rank: int, world_size: int) -> int:
    """Episodes rank ``rank`` samples per epoch: ``batch`` split as evenly as possible."""
    if batch < world_size:
        raise LocoDataError(f"batch {batch} is smaller than world_size {world_size}: every rank"
                            " needs at least one episode per epoch")
    return batch // world_size + int(rank < batch % world_size)


def epoch_rng(seed: int, epoch: int, rank: int) -> np.random.Generator:
    """The generator rank ``rank`` samples epoch ``epoch``'s episodes with."""
    return np.random.default_rng([seed, epoch, rank])


def rank_loader(ds: Any, *, layout: Any, stats: Any, batch: int, seed: int, rank: int,
                world_size: int) -> Loader:
    """The loader rank ``rank`` of a ``world_size`` job trains from (normalised episodes)."""

    return Loader(ds, layout=layout, batch_size=rank_batch_size(batch, rank, world_size),
                  mode="episodes", normalize=True, stats=stats, seed=seed, rank=rank,
                  world_size=world_size)


def global_batch(loaders: Sequence[Loader], seed: int, epoch: int) -> Batch:
    """Epoch ``epoch``'s batches of every rank's loader as one batch (ranks in order).

    What a distributed job trains on at that epoch, for reproducing or checking it in one
    process: ``Trainer.train_epoch(batch=global_batch(...))``. ``robot_index`` indexes the
    sorted union of the loaders' robot lists.
    """

    parts = [ld.sample(epoch_rng(seed, epoch, r)) for r, ld in enumerate(loaders)]
    robots = sorted({rid for ld in loaders for rid in ld.robot_list})
    T = max(p.mask.shape[1] for p in parts)

    def pad(a: np.ndarray, value: Any) -> np.ndarray:
        widths = [(0, 0), (0, T - a.shape[1])] + [(0, 0)] * (a.ndim - 2)
        return np.pad(a, widths, constant_values=value)

    remapped = []
    for ld, p in zip(loaders, parts, strict=True):
        lookup = np.array([robots.index(rid) for rid in ld.robot_list] + [-1], np.int64)
        remapped.append(lookup[p.robot_index])  # -1 (padding) picks the trailing -1
    return Batch(
        obs=np.concatenate([pad(p.obs, 0.0) for p in parts]),
        action=np.concatenate([pad(p.action, 0.0) for p in parts]),
        mask=np.concatenate([pad(p.mask, False) for p in parts]),
        is_first=np.concatenate([pad(p.is_first, False) for p in parts]),
        frame_index=np.concatenate([pad(p.frame_index, -1) for p in parts]),
        lengths=np.concatenate([p.lengths for p in parts]),
        episode_index=np.concatenate([p.episode_index for p in parts]),
        robot_ids=np.concatenate([p.robot_ids for p in parts]),
        robot_index=np.concatenate([pad(r, -1) for r in remapped]),
    )


def batch_to(batch: EpochBatch, device: torch.device) -> EpochBatch:
    """The batch's tensors on ``device`` (the same object when they are there already)."""
    if batch.obs.device == device:
        return batch
    return dataclasses.replace(batch, obs=batch.obs.to(device), action=batch.action.to(device),
                               mask=batch.mask.to(device), first=batch.first.to(device))


def optimizer_state_to(opt: torch.optim.Optimizer, device: torch.device) -> None:
    """Move Adam's moment tensors to ``device`` (``step`` counters stay on the CPU)."""
    for state in opt.state.values():
        for key, value in state.items():
            if key != "step" and torch.is_tensor(value):
                state[key] = value.to(device)


def all_reduce_sum(values: Sequence[float], device: torch.device) -> list[float]:
    """Elementwise sum of ``values`` over the ranks (float64)."""
    import torch.distributed as dist  # noqa: PLC0415 - torch (the bc extra)

    t = torch.tensor(list(values), dtype=torch.float64, device=device)
    dist.all_reduce(t, op=dist.ReduceOp.SUM)
    return t.tolist()


def all_reduce_max(value: int, device: torch.device) -> int:
    """The maximum of ``value`` over the ranks."""
    import torch.distributed as dist  # noqa: PLC0415 - torch (the bc extra)

    t = torch.tensor([int(value)], dtype=torch.int64, device=device)
    dist.all_reduce(t, op=dist.ReduceOp.MAX)
    return int(t.item())


class GradientAverager:
    """Frame-weighted gradient all-reduce, one collective per update (``before_step`` hook).

    Call :meth:`plan` once per epoch with the rank's batch, then the object itself between
    every ``backward`` and ``opt.step`` (``train_on_batch(before_step=averager)``).

    Args:
        params: the parameters the optimizer updates (same order on every rank).
        device: where the gradients live (the flat buffer is built there).
    """

    def __init__(self, params: Sequence[torch.nn.Parameter], device: torch.device) -> None:
        self.params = list(params)
        self.device = device
        self._weights: list[float] = []
        self._chunk = 0

    def plan(self, batch: EpochBatch, tbptt: int, n_steps: int) -> None:
        """Weights of this rank for each chunk: its valid frames / all ranks' valid frames."""
        chunks = -(-n_steps // tbptt)
        counts = batch.mask.sum(0).to(torch.float64).cpu()  # valid frames per time step
        local = [float(counts[k * tbptt:(k + 1) * tbptt].sum()) for k in range(chunks)]
        total = all_reduce_sum(local, self.device)
        self._weights = [n / t if t > 0 else 0.0 for n, t in zip(local, total, strict=True)]
        self._chunk = 0

    def __call__(self) -> None:
        import torch.distributed as dist  # noqa: PLC0415 - torch (the bc extra)

        if self._chunk >= len(self._weights):
            raise LocoDataError("GradientAverager: more updates than planned for this epoch")
        weight = self._weights[self._chunk]
        self._chunk += 1
        grads = [p.grad if p.grad is not None else torch.zeros_like(p) for p in self.params]
        flat = torch.cat([g.reshape(-1) for g in grads])
        flat.mul_(weight)
        dist.all_reduce(flat, op=dist.ReduceOp.SUM)
        offset = 0
        for p in self.params:
            n = p.numel()
            p.grad = flat[offset:offset + n].view_as(p)
            offset += n
