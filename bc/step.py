"""One control step of a trained GRoQ-LoCO policy with explicit state: the deployed graph.

The state is a tuple of plain tensors, so the same module runs in torch and exports to a
single-step ONNX graph (``state in -> action, state out``):

=============  ====================  ===========================================================
name           shape                 meaning
=============  ====================  ===========================================================
``obs_kv``     ``[N, W, 2·emb]``     key | value projections of the encoded-observation history
``gru_kv``     ``[N, W, 2·gru]``     key | value projections of the GRU-output history
``valid``      ``[N, W]``            1.0 for slots holding an entry of the current episode
``h``          ``[N, gru]``          GRU hidden state
=============  ====================  ===========================================================

The histories are fixed-size FIFO buffers, newest entry last. Entries are stored already
projected (``K e``, ``V e``): the positional part ``K·PE(age)`` is a constant added per slot, so a
step projects one new entry instead of the whole window. An all-zero state is the episode start.
The input ``obs`` is the *raw* layout vector; normalisation happens inside.

Example:
    >>> step = PolicyStep(model, mean, std)                 # doctest: +SKIP
    >>> state = step.initial_state(num_envs=1)              # doctest: +SKIP
    >>> action, *state = step(obs_raw_layout[None], *state) # doctest: +SKIP

The weights are copied out of the model when the step is built (rebuild it after training).
"""

from __future__ import annotations

import math

import torch
from torch import Tensor, nn
from torch.nn import functional as F

from locodata.bc.model import GroqLoco, SingleQueryAttention

STATE_NAMES = ("obs_kv", "gru_kv", "valid", "h")


class _StepAttention(nn.Module):
    """Single-query attention over a projected FIFO history ``[N, W, 2 dim]`` (keys | values)."""

    def __init__(self, att: SingleQueryAttention, pe: Tensor) -> None:
        super().__init__()
        self.heads, self.head_dim, self.dim = att.heads, att.head_dim, att.dim
        self.window = pe.shape[0]
        scale = 1.0 / math.sqrt(att.head_dim)
        w_kv = torch.cat([att.k_proj.weight, att.v_proj.weight]).detach()
        self.register_buffer("w_kv_t", w_kv.T.contiguous())
        self.register_buffer("w_q_t", (att.q_proj.weight.T * scale).detach().contiguous())
        self.register_buffer("b_q", (att.q_proj(pe[0]) * scale).detach())  # PE(0) folded in
        self.register_buffer("kv_pe", (pe.flip(0) @ w_kv.T).detach())  # slot i holds age W-1-i
        self.register_buffer("b_v", att.v_proj.bias.detach().clone())
        self.out_proj = att.out_proj

    def forward(self, x: Tensor, kv_buf: Tensor, neg: Tensor) -> tuple[Tensor, Tensor]:
        W, nh, hd, d = self.window, self.heads, self.head_dim, self.dim
        kv_buf = torch.cat([kv_buf[:, 1:], (x @ self.w_kv_t)[:, None]], 1)
        keys, values = (kv_buf + self.kv_pe).reshape(-1, W, 2 * nh, hd).split(nh, dim=2)
        q = (x @ self.w_q_t + self.b_q).reshape(-1, 1, nh, hd)
        p = torch.softmax((keys * q).sum(-1) + neg, dim=1)  # [N, W, heads]
        out = (p[..., None] * values).sum(1).reshape(-1, d)
        return self.out_proj(out + self.b_v), kv_buf


class PolicyStep(nn.Module):
    """``(obs_raw [N, D], *state) -> (action [N, A], *next_state)`` for a trained model.

    Args:
        model: the trained network (its weights are read when the step is built).
        obs_mean, obs_std: ``[D]`` normalisation of the layout vector (global dataset stats).
    """

    def __init__(self, model: GroqLoco, obs_mean: Tensor, obs_std: Tensor) -> None:
        super().__init__()
        c = model.config
        self.config = c
        self.encoder = model.encoder
        self.head = model.head
        self.obs_attention = _StepAttention(model.obs_attention, model.pe_obs)
        self.gru_attention = _StepAttention(model.gru_attention, model.pe_gru)
        gru = model.gru
        self.register_buffer("w_ih_t", gru.weight_ih_l0.detach().T.contiguous())
        self.register_buffer("w_hh_t", gru.weight_hh_l0.detach().T.contiguous())
        self.register_buffer("b_ih", gru.bias_ih_l0.detach().clone())
        self.register_buffer("b_hh", gru.bias_hh_l0.detach().clone())
        self.register_buffer("obs_mean", torch.as_tensor(obs_mean, dtype=torch.float32))
        self.register_buffer("inv_std", 1.0 / torch.as_tensor(obs_std, dtype=torch.float32))

    def initial_state(self, num_envs: int = 1) -> tuple[Tensor, ...]:
        """The all-zero state: empty histories (an episode start)."""
        c = self.config
        return (
            torch.zeros(num_envs, c.window, 2 * c.emb_dim),
            torch.zeros(num_envs, c.window, 2 * c.gru_hidden),
            torch.zeros(num_envs, c.window),
            torch.zeros(num_envs, c.gru_hidden),
        )

    def forward(
        self, obs: Tensor, obs_kv: Tensor, gru_kv: Tensor, valid: Tensor, h: Tensor
    ) -> tuple[Tensor, Tensor, Tensor, Tensor, Tensor]:
        G = self.config.gru_hidden
        e = self.encoder((obs - self.obs_mean) * self.inv_std)
        valid = F.pad(valid[:, 1:], (0, 1), value=1.0)
        neg = ((valid - 1.0) * 1e30)[..., None]  # 0 on valid slots, -1e30 (exp -> 0) elsewhere
        h1, obs_kv = self.obs_attention(e, obs_kv, neg)
        gx = torch.cat([e, h1], -1) @ self.w_ih_t + self.b_ih
        gh = h @ self.w_hh_t + self.b_hh
        gx_rz, gx_n = gx.split([2 * G, G], dim=1)
        gh_rz, gh_n = gh.split([2 * G, G], dim=1)
        r, z = torch.sigmoid(gx_rz + gh_rz).split(G, dim=1)
        n = torch.tanh(gx_n + r * gh_n)
        h = n + z * (h - n)  # (1 - z) n + z h
        h2, gru_kv = self.gru_attention(h, gru_kv, neg)
        action = self.head(torch.cat([e, h, h2], -1))
        return action, obs_kv, gru_kv, valid, h
