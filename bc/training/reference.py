"""The plain step-by-step GRoQ-LoCO forward pass: the reference the fast paths are tested against.

This is the model exactly as the paper describes it, one control step at a time: append the new
encoded observation to a fixed-size history (newest last), add the positional embeddings, run
torch's own multi-head attention with the newest entry as the only query, step a GRU cell, do the
same over the GRU-output history, and apply the MLP head. It shares the parameters of a
:class:`~locodata.bc.training.network.GroqLoco` but none of its forward code.

Example:
    >>> ref = ReferenceRunner(model)                                    # doctest: +SKIP
    >>> actions = ref.run(obs, reset=batch_is_first, tbptt=20)          # doctest: +SKIP
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import torch
from torch import Tensor
from torch.nn import functional as F

from locodata.bc.training.epoch import EpochResult, _accumulate
from locodata.bc.training.network import GroqLoco, SingleQueryAttention


@dataclass
class ReferenceState:
    """Right-aligned history buffers ``[B, W, d]`` (newest last), validity ``[B, W]``, GRU h."""

    obs_buf: Tensor
    gru_buf: Tensor
    valid: Tensor
    h: Tensor

    def detach(self) -> ReferenceState:
        return ReferenceState(self.obs_buf.detach(), self.gru_buf.detach(), self.valid,
                              self.h.detach())


def mha(att: SingleQueryAttention, query: Tensor, keys: Tensor, valid: Tensor,
        need_weights: bool = False) -> tuple[Tensor, Tensor | None]:
    """torch's MHA with one query: ``query [B, d]``, ``keys [B, W, d]``, ``valid [B, W]``.

    Returns ``(output [B, d], weights [B, heads, W] or None)``.
    """
    out, weights = F.multi_head_attention_forward(
        query[None], keys.transpose(0, 1), keys.transpose(0, 1),
        embed_dim_to_check=att.dim, num_heads=att.heads,
        in_proj_weight=None,
        in_proj_bias=torch.cat([att.q_proj.bias, torch.zeros_like(att.v_proj.bias),
                                att.v_proj.bias]),
        bias_k=None, bias_v=None, add_zero_attn=False, dropout_p=0.0,
        out_proj_weight=att.out_proj.weight, out_proj_bias=att.out_proj.bias,
        training=False, key_padding_mask=~valid, need_weights=need_weights,
        average_attn_weights=False, use_separate_proj_weight=True,
        q_proj_weight=att.q_proj.weight, k_proj_weight=att.k_proj.weight,
        v_proj_weight=att.v_proj.weight,
    )
    return out[0], (weights[:, :, 0] if need_weights else None)


class ReferenceRunner:
    """Step-by-step evaluation of a :class:`GroqLoco` (slow, obviously correct)."""

    def __init__(self, model: GroqLoco) -> None:
        self.model = model
        # age k sits at buffer slot W-1-k, so the slot order of the table is reversed
        self.pe_obs_slots = model.pe_obs.flip(0)
        self.pe_gru_slots = model.pe_gru.flip(0)

    def initial_state(self, batch: int) -> ReferenceState:
        c = self.model.config
        return ReferenceState(
            torch.zeros(batch, c.window, c.emb_dim), torch.zeros(batch, c.window, c.gru_hidden),
            torch.zeros(batch, c.window, dtype=torch.bool), torch.zeros(batch, c.gru_hidden),
        )

    def step(
        self, obs: Tensor, state: ReferenceState, reset: Tensor | None = None
    ) -> tuple[Tensor, ReferenceState]:
        """One control step: ``obs [B, obs_dim]`` -> ``(action [B, A], state)``."""
        action, state, _ = self._step(obs, state, reset, need_weights=False)
        return action, state

    def step_with_weights(
        self, obs: Tensor, state: ReferenceState, reset: Tensor | None = None
    ) -> tuple[Tensor, ReferenceState, tuple[Tensor, Tensor]]:
        """:meth:`step` plus both blocks' attention weights ``[B, heads, W]`` by buffer slot
        (slot ``W-1`` is the newest entry)."""
        return self._step(obs, state, reset, need_weights=True)

    def _step(self, obs: Tensor, state: ReferenceState, reset: Tensor | None,
              need_weights: bool) -> tuple[Tensor, ReferenceState, Any]:
        m = self.model
        valid, h = state.valid, state.h
        if reset is not None:
            valid = valid & ~reset[:, None]
            h = h * (~reset).to(h.dtype)[:, None]
        e = m.encoder(obs)
        obs_buf = torch.cat([state.obs_buf[:, 1:], e[:, None]], 1)
        valid = torch.cat([valid[:, 1:], torch.ones_like(valid[:, :1])], 1)
        h1, p1 = mha(m.obs_attention, e + m.pe_obs[0], obs_buf + self.pe_obs_slots, valid,
                     need_weights)
        gru = m.gru
        h = torch.gru_cell(torch.cat([e, h1], -1), h, gru.weight_ih_l0, gru.weight_hh_l0,
                           gru.bias_ih_l0, gru.bias_hh_l0)
        gru_buf = torch.cat([state.gru_buf[:, 1:], h[:, None]], 1)
        h2, p2 = mha(m.gru_attention, h + m.pe_gru[0], gru_buf + self.pe_gru_slots, valid,
                     need_weights)
        action = m.head(torch.cat([e, h, h2], -1))
        return action, ReferenceState(obs_buf, gru_buf, valid, h), (p1, p2)

    def run(
        self,
        obs: Tensor,
        reset: Tensor | None = None,
        state: ReferenceState | None = None,
        tbptt: int | None = None,
    ) -> tuple[Tensor, ReferenceState]:
        """Steps over ``obs [B, T, obs_dim]``; detaches the state every ``tbptt`` steps."""
        state = state or self.initial_state(obs.shape[0])
        outs = []
        for t in range(obs.shape[1]):
            if tbptt and t and t % tbptt == 0:
                state = state.detach()
            a, state = self.step(obs[:, t], state, None if reset is None else reset[:, t])
            outs.append(a)
        return torch.stack(outs, 1), state


def reference_train_on_batch(
    model: GroqLoco,
    loss_fn: Any,
    opt: torch.optim.Optimizer,
    batch: Any,
    *,
    tbptt: int,
    warm: bool,
) -> Any:
    """:func:`locodata.bc.training.epoch.train_on_batch` with the step-by-step model: every row
    of the padded batch, every step, the masks doing the rest (the paper's procedure as written)."""

    runner = ReferenceRunner(model)
    res = EpochResult()
    B, n_steps = batch.obs.shape[:2]
    state = runner.initial_state(B)
    for k in range(0, n_steps, tbptt):
        opt.zero_grad(set_to_none=True)
        sl = (slice(None), slice(k, k + tbptt))
        pred, state = runner.run(batch.obs[sl], batch.first[sl], state=state)
        _accumulate(res, loss_fn, pred, batch.action[sl], batch.mask[sl])
        state = runner.initial_state(B) if warm else state.detach()
        opt.step()
        res.updates += 1
    return res
