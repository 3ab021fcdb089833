"""Attention weights of a trained GRoQ-LoCO policy over its history window (the paper's appendix).

Both attention blocks have one query per step (the newest entry) and keys over the last ``W``
entries. :func:`attention_weights` replays a sequence of observations step by step, exactly as
the deployed policy computes it, and returns the softmax weights of every head indexed by *age*
(age 0 = the newest entry, age ``k`` = the entry ``k`` steps old). Ages before the episode start
get weight 0, so each row sums to one over the valid ages.

Example:
    >>> model, cfg, mean, std = load_model("runs/a")                     # doctest: +SKIP
    >>> w = attention_weights(model, (raw_obs - mean) / std)              # doctest: +SKIP
    >>> w["obs"].shape, w["gru"].shape      # [T, heads, W] each          # doctest: +SKIP
"""

from __future__ import annotations

import os

import numpy as np
import torch
from locodata.bc.model import GroqLoco, SingleQueryAttention
from torch import Tensor
from torch.nn import functional as F

BLOCKS = ("obs", "gru")


def _mha_weights(att: SingleQueryAttention, query: Tensor, keys: Tensor,
                 valid: Tensor) -> tuple[Tensor, Tensor]:
    """torch's MHA with one query, returning ``(output [B, d], weights [B, heads, W])``."""
    out, weights = F.multi_head_attention_forward(
        query[None], keys.transpose(0, 1), keys.transpose(0, 1),
        embed_dim_to_check=att.dim, num_heads=att.heads,
        in_proj_weight=None,
        in_proj_bias=torch.cat([att.q_proj.bias, torch.zeros_like(att.v_proj.bias),
                                att.v_proj.bias]),
        bias_k=None, bias_v=None, add_zero_attn=False, dropout_p=0.0,
        out_proj_weight=att.out_proj.weight, out_proj_bias=att.out_proj.bias,
        training=False, key_padding_mask=~valid, need_weights=True,
        average_attn_weights=False, use_separate_proj_weight=True,
        q_proj_weight=att.q_proj.weight, k_proj_weight=att.k_proj.weight,
        v_proj_weight=att.v_proj.weight,
    )
    return out[0], weights[:, :, 0]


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
    W = c.window
    pe_obs_slots, pe_gru_slots = model.pe_obs.flip(0), model.pe_gru.flip(0)
    obs_buf = torch.zeros(B, W, c.emb_dim)
    gru_buf = torch.zeros(B, W, c.gru_hidden)
    valid = torch.zeros(B, W, dtype=torch.bool)
    h = torch.zeros(B, c.gru_hidden)
    w_obs = torch.zeros(B, T, c.heads, W)
    w_gru = torch.zeros(B, T, c.heads, W)
    actions = torch.zeros(B, T, c.action_dim)
    gru = model.gru
    for t in range(T):
        e = model.encoder(x[:, t])
        obs_buf = torch.cat([obs_buf[:, 1:], e[:, None]], 1)
        valid = torch.cat([valid[:, 1:], torch.ones_like(valid[:, :1])], 1)
        h1, p1 = _mha_weights(model.obs_attention, e + model.pe_obs[0], obs_buf + pe_obs_slots,
                              valid)
        h = torch.gru_cell(torch.cat([e, h1], -1), h, gru.weight_ih_l0, gru.weight_hh_l0,
                           gru.bias_ih_l0, gru.bias_hh_l0)
        gru_buf = torch.cat([gru_buf[:, 1:], h[:, None]], 1)
        h2, p2 = _mha_weights(model.gru_attention, h + model.pe_gru[0], gru_buf + pe_gru_slots,
                              valid)
        actions[:, t] = model.head(torch.cat([e, h, h2], -1))
        # slot i holds age W-1-i: flip so that index k is age k
        w_obs[:, t] = p1.flip(-1)
        w_gru[:, t] = p2.flip(-1)
    out = {"obs": w_obs.numpy(), "gru": w_gru.numpy(), "action": actions.numpy()}
    return {k: v[0] for k, v in out.items()} if single else out


def run_attention_weights(run: str | os.PathLike, raw_obs: np.ndarray) -> dict[str, np.ndarray]:
    """:func:`attention_weights` of a run directory on *raw* layout vectors ``[T, D]``.

    The vectors are normalised with the run's stored statistics, as the deployed policy does.
    """
    from locodata.bc.policy import load_model

    from locodata.errors import LocoDataError

    model, _, mean, std = load_model(run)
    x = np.asarray(raw_obs, np.float32)
    if x.ndim not in (2, 3) or x.shape[-1] != mean.shape[0]:
        raise LocoDataError(f"{run}: observations of shape {x.shape} do not fit the model"
                            f" (last dimension {mean.shape[0]})")
    return attention_weights(model, (x - mean.numpy()) / std.numpy())


__all__ = ["BLOCKS", "attention_weights", "run_attention_weights"]
