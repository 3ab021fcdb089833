"""One control step of a trained GRoQ-LoCO policy with explicit state: the deployed graph.

The state is a tuple of plain tensors, so the same module runs in torch and exports to a
single-step ONNX graph (``state in -> action, state out``):

=========  ========================  ==========================================================
name       shape                     meaning
=========  ========================  ==========================================================
``obs_k``  ``[N, heads, hd, W]``     key projections of the encoded-observation history
``obs_v``  ``[N, heads, W, hd]``     value projections of the same
``gru_k``  ``[N, heads, hd_g, W]``   key projections of the GRU-output history
``gru_v``  ``[N, heads, W, hd_g]``   value projections of the same
``steps``  ``[N, 1]``                steps since the episode start, capped at W (valid slots)
``h``      ``[N, gru]``              GRU hidden state
=========  ========================  ==========================================================

The histories are fixed-size FIFO buffers along the ``W`` axis, newest entry last; ``hd`` is
``emb / heads``. Entries are stored already projected (``K e``, ``V e``): the positional part
``K·PE(age)`` is a per-slot constant, so a step projects one new entry instead of the whole
window. An all-zero state is the episode start. The input ``obs`` is the *raw* layout vector: the
normalisation is folded into the encoder's first layer.

Example:
    >>> step = PolicyStep(model, mean, std)                 # doctest: +SKIP
    >>> state = step.initial_state(num_envs=1)              # doctest: +SKIP
    >>> action, *state = step(obs_raw_layout[None], *state) # doctest: +SKIP

The weights are copied out of the model when the step is built (rebuild it after training).
"""

from __future__ import annotations

import math

import torch
from locodata.bc.model import GroqLoco, SingleQueryAttention
from torch import Tensor, nn

STATE_NAMES = ("obs_k", "obs_v", "gru_k", "gru_v", "steps", "h")


class _StepAttention(nn.Module):
    """Single-query attention over projected FIFO histories (keys ``[N, h, hd, W]``, values
    ``[N, h, W, hd]``, newest slot last)."""

    def __init__(self, att: SingleQueryAttention, pe: Tensor) -> None:
        super().__init__()
        self.heads, self.head_dim, self.dim = nh, hd, d = att.heads, att.head_dim, att.dim
        W = pe.shape[0]
        scale = 1.0 / math.sqrt(hd)
        with torch.no_grad():
            slots = pe.flip(0)  # slot i holds age W-1-i
            self.register_buffer("w_k_t", att.k_proj.weight.T.contiguous())
            self.register_buffer("w_v_t", att.v_proj.weight.T.contiguous())
            self.register_buffer("w_q_t", (att.q_proj.weight.T * scale).contiguous())
            self.register_buffer("b_q", att.q_proj(pe[0]) * scale)  # PE(0) and 1/sqrt(hd) in
            k_pe = (slots @ att.k_proj.weight.T).reshape(W, nh, hd).permute(1, 2, 0)
            v_pe = (slots @ att.v_proj.weight.T).reshape(W, nh, hd).transpose(0, 1)
            self.register_buffer("k_pe", k_pe.contiguous())  # [h, hd, W]
            self.register_buffer("v_pe", v_pe.contiguous())  # [h, W, hd]
            # the value bias passes through the (weights sum to one) average: fold it in
            self.out_proj = nn.Linear(d, d)
            self.out_proj.weight.copy_(att.out_proj.weight)
            self.out_proj.bias.copy_(att.out_proj.bias + att.out_proj.weight @ att.v_proj.bias)

    def forward(self, x: Tensor, k_buf: Tensor, v_buf: Tensor, neg: Tensor
                ) -> tuple[Tensor, Tensor, Tensor]:
        nh, hd = self.heads, self.head_dim
        k_buf = torch.cat([k_buf[..., 1:], (x @ self.w_k_t).reshape(-1, nh, hd, 1)], 3)
        v_buf = torch.cat([v_buf[:, :, 1:], (x @ self.w_v_t).reshape(-1, nh, 1, hd)], 2)
        q = (x @ self.w_q_t + self.b_q).reshape(-1, nh, 1, hd)
        p = torch.softmax(q @ (k_buf + self.k_pe) + neg, dim=-1)  # [N, h, 1, W]
        out = (p @ (v_buf + self.v_pe)).reshape(-1, self.dim)
        return self.out_proj(out), k_buf, v_buf


class PolicyStep(nn.Module):
    """``(obs_raw [N, D], *state) -> (action [N, A], *next_state)`` for a trained model.

    Args:
        model: the trained network (its weights are read when the step is built).
        obs_mean, obs_std: ``[D]`` normalisation of the layout vector (global dataset stats).
    """

    def __init__(self, model: GroqLoco, obs_mean: Tensor, obs_std: Tensor) -> None:
        super().__init__()
        c = self.config = model.config
        self.obs_mean = torch.as_tensor(obs_mean, dtype=torch.float32).clone()
        self.obs_std = torch.as_tensor(obs_std, dtype=torch.float32).clone()
        lin = model.encoder[0]
        with torch.no_grad():  # (o - mean) / std then W: one affine map
            self.normalise_and_embed = nn.Linear(lin.in_features, lin.out_features)
            w = lin.weight / self.obs_std
            self.normalise_and_embed.weight.copy_(w)
            self.normalise_and_embed.bias.copy_(lin.bias - w @ self.obs_mean)
        self.encoder_tail = model.encoder[1:]  # ELU, LayerNorm
        self.obs_attention = _StepAttention(model.obs_attention, model.pe_obs)
        self.gru_attention = _StepAttention(model.gru_attention, model.pe_gru)
        self.head = model.head
        gru = model.gru
        self.register_buffer("w_ih_t", gru.weight_ih_l0.detach().T.contiguous())
        self.register_buffer("w_hh_t", gru.weight_hh_l0.detach().T.contiguous())
        self.register_buffer("b_ih", gru.bias_ih_l0.detach().clone())
        self.register_buffer("b_hh", gru.bias_hh_l0.detach().clone())
        self.register_buffer("ages", torch.arange(c.window - 1, -1, -1, dtype=torch.float32))

    def initial_state(self, num_envs: int = 1) -> tuple[Tensor, ...]:
        """The all-zero state: empty histories (an episode start)."""
        c = self.config
        nh, W = c.heads, c.window
        hd, hg = c.emb_dim // nh, c.gru_hidden // nh
        return (
            torch.zeros(num_envs, nh, hd, W), torch.zeros(num_envs, nh, W, hd),
            torch.zeros(num_envs, nh, hg, W), torch.zeros(num_envs, nh, W, hg),
            torch.zeros(num_envs, 1), torch.zeros(num_envs, c.gru_hidden),
        )

    def forward(
        self, obs: Tensor, obs_k: Tensor, obs_v: Tensor, gru_k: Tensor, gru_v: Tensor,
        steps: Tensor, h: Tensor,
    ) -> tuple[Tensor, ...]:
        G, W = self.config.gru_hidden, self.config.window
        e = self.encoder_tail(self.normalise_and_embed(obs))
        steps = torch.clamp(steps + 1.0, max=float(W))
        # 0 on slots of this episode, -1e30 (exp underflows to 0) on older ones
        neg = torch.where(self.ages < steps, 0.0, -1e30).reshape(-1, 1, 1, W)
        h1, obs_k, obs_v = self.obs_attention(e, obs_k, obs_v, neg)
        gx_rz, gx_n = (torch.cat([e, h1], -1) @ self.w_ih_t + self.b_ih).split([2 * G, G], 1)
        gh_rz, gh_n = (h @ self.w_hh_t + self.b_hh).split([2 * G, G], 1)
        r, z = torch.sigmoid(gx_rz + gh_rz).split(G, 1)
        n = torch.tanh(gx_n + r * gh_n)
        h = n + z * (h - n)  # (1 - z) n + z h
        h2, gru_k, gru_v = self.gru_attention(h, gru_k, gru_v, neg)
        action = self.head(torch.cat([e, h, h2], -1))
        return action, obs_k, obs_v, gru_k, gru_v, steps, h
