"""One control step of a trained GRoQ-LoCO policy with explicit state: the deployed graph.

The state is a tuple of plain tensors, so the same module runs in torch and exports to a
single-step ONNX graph (``state in -> action, state out``):

============  ==================  ==============================================================
name          shape               meaning
============  ==================  ==============================================================
``obs_hist``  ``[N, W, emb]``     encoded observations ``e``, newest slot last
``gru_hist``  ``[N, W, gru]``     GRU outputs, newest slot last (the newest is the GRU state)
``steps``     ``[N, 1]`` int64    steps since the episode start, capped at W (valid slots)
============  ==================  ==============================================================

An all-zero state is the episode start. The input ``obs`` is the *raw* layout vector: the step
subtracts the dataset mean and the division by the std is folded into the encoder's first layer.

The step is arranged for few, cheap operations at batch 1 (a CPU control loop pays per op):

- the histories hold the raw entries; a head's score of entry ``j`` is
  ``q_h · K_h(x_j + PE) = (K_hᵀ q_h) · (x_j + PE)``, so one matmul from the newest entry gives
  the four 64-wide "key-space" queries (the query and key projections folded), and the
  value and output projections fold the same way (``Σ_j p_j V_h(x_j + PE) = V_h Σ_j p_j (..)``):
  attention over W entries is two small matmuls per block, with no per-entry projection;
- the positional table is a per-slot constant (slot ``i`` holds age ``W-1-i``) added once;
- the episode-start mask is a table row looked up by ``steps``;
- the GRU cell is one matmul on ``[x; h]`` (gates ``r, z`` summed inside it) plus elementwise ops.

All of this is exact algebra on the trained weights (tested against the step-by-step reference
to 1e-5). The weights are copied out of the model when the step is built (rebuild it after
training).

Example:
    >>> step = PolicyStep(model, mean, std)                 # doctest: +SKIP
    >>> state = step.initial_state(num_envs=1)              # doctest: +SKIP
    >>> action, *state = step(obs_raw_layout[None], *state) # doctest: +SKIP
"""

from __future__ import annotations

import math

import torch
from torch import Tensor, nn
from torch.nn import functional as F

from locodata.bc.training.network import GroqLoco, SingleQueryAttention
from locodata.dataset.stats import CONSTANT_STD

# an additive score that makes exp() underflow to exactly 0 (masked entries)
MASKED = -1e30


class _StepAttention(nn.Module):
    """Single-query attention of one block over a raw FIFO history ``[N, W, d]``.

    Buffers (all stored transposed for ``x @ w``): ``w_q [d, heads*d]`` maps the newest entry to
    the per-head key-space queries (``K_hᵀ W_q,h / sqrt(hd)``, with ``PE(0)`` and the query bias
    in ``b_q``); ``w_o [heads*d, d]`` maps the per-head weighted sums of entries to the block
    output (``W_o,h V_h``, value bias folded into ``b_o``: the weights sum to one).
    """

    def __init__(self, att: SingleQueryAttention, pe: Tensor) -> None:
        super().__init__()
        nh, hd, d = att.heads, att.head_dim, att.dim
        self.heads, self.dim = nh, d
        scale = 1.0 / math.sqrt(hd)
        with torch.no_grad():
            wq = att.q_proj.weight.view(nh, hd, d)
            wk = att.k_proj.weight.view(nh, hd, d)
            wv = att.v_proj.weight.view(nh, hd, d)
            q_bias = (att.q_proj.weight @ pe[0] + att.q_proj.bias).view(nh, hd)
            w_q = torch.einsum("hkd,hke->hde", wk, wq).reshape(nh * d, d) * scale
            b_q = torch.einsum("hkd,hk->hd", wk, q_bias).reshape(nh * d) * scale
            wo = att.out_proj.weight.view(d, nh, hd)
            w_o = torch.einsum("ohk,hkd->ohd", wo, wv).reshape(d, nh * d)
            b_o = att.out_proj.bias + att.out_proj.weight @ att.v_proj.bias
        self.register_buffer("w_q", w_q.T.contiguous())
        self.register_buffer("b_q", b_q.contiguous())
        self.register_buffer("w_o", w_o.T.contiguous())
        self.register_buffer("b_o", b_o.detach().clone())
        self.register_buffer("pe_slots", pe.flip(0).contiguous())  # slot i holds age W-1-i

    def constants(self) -> tuple[Tensor, ...]:
        return self.w_q, self.b_q, self.w_o, self.b_o, self.pe_slots

    def forward(self, x: Tensor, hist: Tensor, mask: Tensor) -> tuple[Tensor, Tensor]:
        return _attend(x, hist, mask, self.heads, self.dim, *self.constants())


def _attend(x: Tensor, hist: Tensor, mask: Tensor, heads: int, dim: int, w_q: Tensor,
            b_q: Tensor, w_o: Tensor, b_o: Tensor, pe_slots: Tensor) -> tuple[Tensor, Tensor]:
    """``(block output [N, d], next history)``; ``mask [N, 1, W]`` is 0 or :data:`MASKED`."""
    hist = torch.cat([hist[:, 1:], x.reshape(-1, 1, dim)], 1)
    full = hist + pe_slots
    q = torch.addmm(b_q, x, w_q).reshape(-1, heads, dim)
    p = torch.softmax(torch.bmm(q, full.transpose(1, 2)) + mask, -1)  # [N, heads, W]
    u = torch.bmm(p, full).reshape(-1, heads * dim)
    return torch.addmm(b_o, u, w_o), hist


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
        E, G, W = c.emb_dim, c.gru_hidden, c.window
        lin, norm = model.encoder[0], model.encoder[2]
        with torch.no_grad():  # (o - mean) · (W / std): 1/std folded into W, the mean kept
            # subtracting the mean first keeps a near-constant feature (std at the 1e-6 floor,
            # e.g. a single commanded speed) exact; folding it into the bias as well would
            # cancel two ~1e5-sized terms in float32 (errors ~1e-3 in the action)
            self.register_buffer("obs_shift", self.obs_mean.clone())
            w_enc = (lin.weight / self.obs_std).T.contiguous()
            # a constant input (one commanded speed) reached training only as exactly 0; any
            # other value would enter as ~1e6 x its offset, so its weights are dropped
            w_enc[self.obs_std <= CONSTANT_STD] = 0.0
            self.register_buffer("w_enc", w_enc)
            self.register_buffer("b_enc", lin.bias.detach().clone())
            self.register_buffer("ln_w", norm.weight.detach().clone())
            self.register_buffer("ln_b", norm.bias.detach().clone())
            self.ln_eps = norm.eps
            self.obs_attention = _StepAttention(model.obs_attention, model.pe_obs)
            self.gru_attention = _StepAttention(model.gru_attention, model.pe_gru)
            # one matmul on [x; h] -> [r_pre, z_pre, n_x, n_h] (torch's gate order r, z, n)
            gru = model.gru
            w_ih, w_hh = gru.weight_ih_l0.detach(), gru.weight_hh_l0.detach()
            b_ih, b_hh = gru.bias_ih_l0.detach(), gru.bias_hh_l0.detach()
            X = w_ih.shape[1]
            w_gru = torch.zeros(4 * G, X + G)
            w_gru[:2 * G, :X], w_gru[:2 * G, X:] = w_ih[:2 * G], w_hh[:2 * G]
            w_gru[2 * G:3 * G, :X], w_gru[3 * G:, X:] = w_ih[2 * G:], w_hh[2 * G:]
            self.register_buffer("w_gru", w_gru.T.contiguous())
            self.register_buffer("b_gru", torch.cat([b_ih[:2 * G] + b_hh[:2 * G], b_ih[2 * G:],
                                                     b_hh[2 * G:]]))
            linears = [m for m in model.head if isinstance(m, nn.Linear)]
            self.head_w = [m.weight.detach().T.contiguous() for m in linears]
            self.head_b = [m.bias.detach().clone() for m in linears]
        for i, (hw, hb) in enumerate(zip(self.head_w, self.head_b, strict=True)):
            self.register_buffer(f"head_w{i}", hw)
            self.register_buffer(f"head_b{i}", hb)
        self.gru_hidden, self.emb_dim, self.window = G, E, W
        steps = torch.arange(W + 1)
        # row s (steps before this one): 0 on the newest min(s + 1, W) slots, MASKED elsewhere
        valid = torch.arange(W)[None] >= (W - torch.clamp(steps + 1, max=W))[:, None]
        self.register_buffer("mask_table", torch.where(valid, 0.0, MASKED))  # [W+1, W]
        self.register_buffer("next_steps", torch.clamp(steps + 1, max=W))  # [W+1]

        self._cache_constants()

    def _cache_constants(self) -> None:
        # plain references for the per-step code (a module attribute lookup costs per step)
        n = len(self.head_w)
        self.head_w = [getattr(self, f"head_w{i}") for i in range(n)]
        self.head_b = [getattr(self, f"head_b{i}") for i in range(n)]
        self._const = (self.obs_shift, self.w_enc, self.b_enc, self.ln_w, self.ln_b, self.w_gru,
                       self.b_gru, self.mask_table, self.next_steps)
        self._obs_const = self.obs_attention.constants()
        self._gru_const = self.gru_attention.constants()

    def _apply(self, fn, recurse=True):  # keep the cached references on the moved buffers
        out = super()._apply(fn, recurse)
        self._cache_constants()
        return out

    def initial_state(self, num_envs: int = 1) -> tuple[Tensor, ...]:
        """The all-zero state: empty histories (an episode start)."""
        W = self.window
        return (torch.zeros(num_envs, W, self.emb_dim), torch.zeros(num_envs, W, self.gru_hidden),
                torch.zeros(num_envs, 1, dtype=torch.long))

    def forward(self, obs: Tensor, obs_hist: Tensor, gru_hist: Tensor, steps: Tensor
                ) -> tuple[Tensor, ...]:
        G, E = self.gru_hidden, self.emb_dim
        shift, w_enc, b_enc, ln_w, ln_b, w_gru, b_gru, mask_table, next_steps = self._const
        e = F.layer_norm(F.elu(torch.addmm(b_enc, obs - shift, w_enc)), (E,), ln_w, ln_b,
                         self.ln_eps)
        mask = mask_table[steps]  # [N, 1, W]
        steps = next_steps[steps]
        h = gru_hist[:, -1]
        h1, obs_hist = _attend(e, obs_hist, mask, self.obs_attention.heads, E, *self._obs_const)
        gates = torch.addmm(b_gru, torch.cat([e, h1, h], 1), w_gru)
        rz, n_x, n_h = gates.split([2 * G, G, G], 1)
        r, z = torch.sigmoid(rz).split([G, G], 1)
        n = torch.tanh(n_x + r * n_h)
        h = n + z * (h - n)  # (1 - z) n + z h
        h2, gru_hist = _attend(h, gru_hist, mask, self.gru_attention.heads, G, *self._gru_const)
        x = torch.cat([e, h, h2], 1)
        last = len(self.head_w) - 1
        for i, (w, b) in enumerate(zip(self.head_w, self.head_b, strict=True)):
            x = torch.addmm(b, x, w)
            if i < last:
                x = F.elu(x)
        return x, obs_hist, gru_hist, steps
