"""Attention weights of a trained GRoQ-LoCO policy over its history window (the paper's appendix).

Both attention blocks have one query per step (the newest entry) and keys over the last ``W``
entries. :func:`attention_weights` replays a sequence of observations step by step with the
reference model (:class:`~locodata.bc.training.reference.ReferenceRunner`, which the
deployed policy is tested against), and returns the softmax weights of every head indexed by *age*
(age 0 = the newest entry, age ``k`` = the entry ``k`` steps old). Ages before the episode start
get weight 0, so each row sums to one over the valid ages.

Example:
    >>> model, cfg, mean, std = load_model("runs/a")                     # doctest: +SKIP
    >>> w = attention_weights(model, normalize_observation(raw_obs, mean, std))  # doctest: +SKIP
    >>> w["obs"].shape, w["gru"].shape      # [T, heads, W] each          # doctest: +SKIP
"""

from __future__ import annotations

import os

import numpy as np
import torch
from torch import Tensor

from locodata.bc.checkpoint import load_model
from locodata.bc.training.network import GroqLoco
from locodata.bc.training.reference import ReferenceRunner
from locodata.dataset.stats import normalize_observation
from locodata.errors import LocoDataError

BLOCKS = ("obs", "gru")


@torch.no_grad()
def attention_weights(model: GroqLoco, obs: Tensor | np.ndarray) -> dict[str, np.ndarray]:
    """Per-step, per-head attention weights of both blocks over one or more episodes.

    Args:
        model: the trained network.
        obs: normalised observations ``[T, obs_dim]`` (one episode from its start) or
            ``[B, T, obs_dim]`` (B episodes of equal length).

    Returns:
        ``{"obs": [.., T, heads, W], "gru": [.., T, heads, W], "action": [.., T, A]}`` as float32
        numpy (leading B only when the input had it); weights are indexed by age.
    """
    x = torch.as_tensor(np.asarray(obs), dtype=torch.float32)
    single = x.ndim == 2
    if single:
        x = x[None]
    B, T, _ = x.shape
    c = model.config
    runner = ReferenceRunner(model)
    state = runner.initial_state(B)
    w_obs = torch.zeros(B, T, c.heads, c.window)
    w_gru = torch.zeros(B, T, c.heads, c.window)
    actions = torch.zeros(B, T, c.action_dim)
    for t in range(T):
        actions[:, t], state, (p1, p2) = runner.step_with_weights(x[:, t], state)
        # slot i holds age W-1-i: flip so that index k is age k
        w_obs[:, t] = p1.flip(-1)
        w_gru[:, t] = p2.flip(-1)
    out = {"obs": w_obs.numpy(), "gru": w_gru.numpy(), "action": actions.numpy()}
    return {k: v[0] for k, v in out.items()} if single else out


def run_attention_weights(run: str | os.PathLike, raw_obs: np.ndarray) -> dict[str, np.ndarray]:
    """:func:`attention_weights` of a run directory on *raw* layout vectors ``[T, D]``.

    The vectors are normalised with the run's stored statistics, as the deployed policy does.
    """

    model, _, mean, std = load_model(run)
    x = np.asarray(raw_obs, np.float32)
    if x.ndim not in (2, 3) or x.shape[-1] != mean.shape[0]:
        raise LocoDataError(f"{run}: observations of shape {x.shape} do not fit the model"
                            f" (last dimension {mean.shape[0]})")
    return attention_weights(model, normalize_observation(x, mean.numpy(), std.numpy()))


__all__ = ["BLOCKS", "attention_weights", "run_attention_weights"]
