"""One epoch of the paper's procedure on one sampled batch: chunks of T_u steps, an update each.

:func:`train_on_batch` is the chunk-parallel implementation the trainer uses;
:func:`locodata.bc.training.reference.reference_train_on_batch` does the same with the
step-by-step model.

Example:
    >>> batch = EpochBatch.from_loader(loader.sample())                          # doctest: +SKIP
    >>> stats = train_on_batch(model, loss_fn, opt, batch, tbptt=20, warm=False)  # doctest: +SKIP
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np
import torch
from torch import Tensor

from locodata.bc.training.loss import AdaptiveLoss
from locodata.bc.training.network import GroqLoco


@dataclass
class EpochBatch:
    """A sampled batch as tensors, rows ordered longest first (so active rows are a prefix)."""

    obs: Tensor  # [B, T, D]
    action: Tensor  # [B, T, A]
    mask: Tensor  # [B, T]
    first: Tensor  # [B, T]
    lengths: np.ndarray  # [B]

    @classmethod
    def from_loader(cls, batch: Any) -> EpochBatch:
        order = np.argsort(-batch.lengths, kind="stable")
        return cls(torch.from_numpy(batch.obs[order]), torch.from_numpy(batch.action[order]),
                   torch.from_numpy(batch.mask[order]), torch.from_numpy(batch.is_first[order]),
                   batch.lengths[order])

    @property
    def frames(self) -> int:
        return int(self.mask.sum())


@dataclass
class EpochResult:
    loss_sum: float = 0.0  # loss × valid frames, summed over chunks
    mse_sum: float = 0.0  # squared action error (mean over dims) summed over valid frames
    frames: int = 0
    updates: int = 0


def train_on_batch(
    model: GroqLoco,
    loss_fn: AdaptiveLoss,
    opt: torch.optim.Optimizer,
    batch: EpochBatch,
    *,
    tbptt: int,
    warm: bool,
    n_steps: int | None = None,
    before_step: Callable[[], None] | None = None,
) -> EpochResult:
    """Walk the batch forward in chunks of ``tbptt`` steps with an optimizer step after each.

    Args:
        warm: reset the state after every update (warm-up) instead of only detaching it.
        n_steps: steps to cover (default the longest row; distributed ranks pass the maximum
            over ranks so that every rank takes the same number of updates).
        before_step: called between ``backward`` and ``opt.step`` (gradient all-reduce).
    """
    res = EpochResult()
    n_steps = int(batch.lengths.max()) if n_steps is None else n_steps
    state = model.initial_state(batch.obs.shape[0])
    for k in range(0, n_steps, tbptt):
        rows = int((batch.lengths > k).sum())  # rows whose episode has not ended
        opt.zero_grad(set_to_none=True)
        if rows:
            sl = (slice(0, rows), slice(k, k + tbptt))
            state = state.rows(rows)
            pred, state = model.forward_chunk(batch.obs[sl], state, batch.first[sl])
            _accumulate(res, loss_fn, pred, batch.action[sl], batch.mask[sl])
            state = state.reset() if warm else state.detach()
        if before_step is not None:
            before_step()
        opt.step()
        res.updates += 1
    return res


def _accumulate(res: EpochResult, loss_fn: AdaptiveLoss, pred: Tensor, target: Tensor,
                mask: Tensor) -> None:
    loss = loss_fn(pred, target, mask)
    loss.backward()
    n = int(mask.sum())
    res.frames += n
    res.loss_sum += float(loss.detach()) * n
    with torch.no_grad():
        res.mse_sum += float((((pred - target) ** 2).mean(-1) * mask).sum())


def sample_windows(loader: Any, rng: np.random.Generator, *, windows: int, burn_in: int,
                   tbptt: int, weights: Any = None) -> Any:
    """``windows`` loader windows of ``burn_in + tbptt`` frames for window sampling.

    The trained part (the last ``tbptt`` frames) starts at a uniformly drawn frame of a
    uniformly drawn episode (or as ``weights``, a
    :class:`~locodata.bc.training.oversampling.WindowWeights`, draws them); a start inside the
    first ``burn_in`` frames is rounded down to a multiple of ``tbptt``, so the episode's frame
    0 falls on a chunk boundary of the burn-in (frames before it are masked padding).
    """
    if weights is None:
        rows = rng.integers(0, len(loader.lengths), windows)
        highs = np.maximum(loader.lengths[rows] - tbptt + 1, 1)
        trained = rng.integers(0, highs).astype(np.int64)
    else:
        rows, trained = weights.draw(rng, windows)
    early = trained < burn_in
    trained[early] = trained[early] // tbptt * tbptt
    return loader.windows_batch(rows, trained - burn_in, burn_in + tbptt)


def train_on_windows(
    model: GroqLoco,
    loss_fn: AdaptiveLoss,
    opt: torch.optim.Optimizer,
    batch: EpochBatch,
    *,
    burn_in: int,
    tbptt: int,
) -> EpochResult:
    """One update on a batch of :func:`sample_windows`: the first ``burn_in`` frames fill the
    state without gradient (in chunks of ``tbptt``), the last ``tbptt`` frames are trained."""
    res = EpochResult()
    state = model.initial_state(batch.obs.shape[0], batch.obs.device)
    with torch.no_grad():
        for k in range(0, burn_in, tbptt):
            sl = (slice(None), slice(k, k + tbptt))
            _, state = model.forward_chunk(batch.obs[sl], state, batch.first[sl])
    sl = (slice(None), slice(burn_in, burn_in + tbptt))
    opt.zero_grad(set_to_none=True)
    pred, _ = model.forward_chunk(batch.obs[sl], state.detach(), batch.first[sl])
    _accumulate(res, loss_fn, pred, batch.action[sl], batch.mask[sl])
    opt.step()
    res.updates = 1
    return res
