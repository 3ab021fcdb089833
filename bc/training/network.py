"""The GRoQ-LoCO policy network, with a chunk-parallel forward pass for training.

Per control step ``t`` (paper, Methodology and appendix C):

1. ``e_t = LayerNorm(ELU(W_e o_t + b_e))`` — the observation encoder (``emb_dim`` 64).
2. ``h1_t`` = single-query multi-head attention (4 heads): the query is the newest encoded
   observation, keys/values are the last ``W`` (=100) encoded observations, each with a fixed
   sinusoidal positional embedding added.
3. ``g_t, h_t = GRU([e_t; h1_t], h_{t-1})`` (hidden 64).
4. ``h2_t`` = the same attention over the last ``W`` GRU outputs.
5. ``a_t = MLP([e_t; g_t; h2_t])`` — two hidden layers of 256 with ELU.

Positional embeddings are indexed by *age* (``PE(0)`` on the newest entry, ``PE(k)`` on the entry
``k`` steps old), so they encode recency without fixing a history size. Entries from before the
episode start (or a state reset) are masked out, so an episode's first step attends to itself only.

:meth:`GroqLoco.forward_chunk` evaluates a whole chunk of ``T`` steps at once: both attentions for
all queries of the chunk as one banded causal attention over ``[carried history ; chunk]``, and
the GRU fused over the chunk. Because projections are linear, ``K(x + PE(age)) = Kx + K·PE(age)``:
each entry is projected once per chunk, the positional part once per model. The step-by-step
reference (:mod:`locodata.bc.training.reference`) and the deployed single step
(:mod:`locodata.bc.deploy.step`) compute the same function.

Example:
    >>> model = GroqLoco(GroqLocoConfig())                         # doctest: +SKIP
    >>> state = model.initial_state(batch=8)                       # doctest: +SKIP
    >>> actions, state = model.forward_chunk(obs[:, :20], state)   # doctest: +SKIP
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, fields
from typing import Any

import torch
from torch import Tensor, nn
from torch.nn import functional as F

from locodata.errors import LocoDataError


@dataclass
class GroqLocoConfig:
    """Model hyper-parameters (defaults: the paper's table)."""

    obs_dim: int = 57
    action_dim: int = 12
    emb_dim: int = 64
    heads: int = 4
    window: int = 100
    gru_hidden: int = 64
    mlp_hidden: int = 256
    mlp_layers: int = 2
    pe_base: float = 10000.0

    def __post_init__(self) -> None:

        for name in ("obs_dim", "action_dim", "emb_dim", "heads", "window", "gru_hidden",
                     "mlp_hidden", "mlp_layers"):
            if int(getattr(self, name)) <= 0:
                raise LocoDataError(f"model config: {name} must be positive")
        for dim_name in ("emb_dim", "gru_hidden"):
            if getattr(self, dim_name) % self.heads or getattr(self, dim_name) % 2:
                raise LocoDataError(
                    f"model config: {dim_name}={getattr(self, dim_name)} must be even and"
                    f" divisible by heads={self.heads}"
                )

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> GroqLocoConfig:
        names = {f.name for f in fields(cls)}
        return cls(**{k: v for k, v in d.items() if k in names})


def sinusoidal_table(length: int, dim: int, base: float = 10000.0) -> Tensor:
    """``PE[k, 2i] = sin(k / base^(2i/dim))``, ``PE[k, 2i+1] = cos(...)`` for k < length."""
    pos = torch.arange(length, dtype=torch.float64)[:, None]
    freq = base ** (-torch.arange(0, dim, 2, dtype=torch.float64) / dim)
    table = torch.zeros(length, dim, dtype=torch.float64)
    table[:, 0::2] = torch.sin(pos * freq)
    table[:, 1::2] = torch.cos(pos * freq)
    return table.float()


@dataclass
class ChunkState:
    """What a chunk carries to the next: both histories (newest last), their validity, GRU h.

    Attributes:
        obs_hist: ``[B, W, emb]`` encoded observations.
        gru_hist: ``[B, W, gru]`` GRU outputs.
        valid: ``[B, W]`` bool, false for slots before the episode start / last reset.
        h: ``[B, gru]`` GRU hidden state.
    """

    obs_hist: Tensor
    gru_hist: Tensor
    valid: Tensor
    h: Tensor

    def detach(self) -> ChunkState:
        """Truncate BPTT here."""
        return ChunkState(self.obs_hist.detach(), self.gru_hist.detach(), self.valid,
                          self.h.detach())

    def rows(self, n: int) -> ChunkState:
        """The first ``n`` rows (a view)."""
        if n == self.h.shape[0]:
            return self
        return ChunkState(self.obs_hist[:n], self.gru_hist[:n], self.valid[:n], self.h[:n])

    def reset(self, rows: Tensor | None = None) -> ChunkState:
        """Empty the histories and zero ``h`` (all rows, or where the bool ``rows`` is true)."""
        if rows is None:
            return ChunkState(torch.zeros_like(self.obs_hist), torch.zeros_like(self.gru_hist),
                              torch.zeros_like(self.valid), torch.zeros_like(self.h))
        keep = (~rows).to(self.h.dtype)
        return ChunkState(self.obs_hist * keep[:, None, None], self.gru_hist * keep[:, None, None],
                          self.valid & ~rows[:, None], self.h * keep[:, None])


class SingleQueryAttention(nn.Module):
    """Multi-head attention whose only query is the newest history entry.

    Parameters are those of a standard MHA (separate q/k/v projections and an output
    projection), so ``torch.nn.functional.multi_head_attention_forward`` can use them directly.
    The key projection has no bias: it would add the same score to every key of a query, which
    the softmax removes. The value bias is added after the weighted sum (weights sum to one).
    """

    def __init__(self, dim: int, heads: int) -> None:
        super().__init__()
        self.dim, self.heads, self.head_dim = dim, heads, dim // heads
        self.q_proj = nn.Linear(dim, dim)
        self.k_proj = nn.Linear(dim, dim, bias=False)  # a key bias cancels in the softmax
        self.v_proj = nn.Linear(dim, dim)
        self.out_proj = nn.Linear(dim, dim)

    def _split(self, x: Tensor) -> Tensor:  # [B, L, dim] -> [B, heads, L, head_dim]
        return x.unflatten(-1, (self.heads, self.head_dim)).transpose(1, 2)

    def chunk(self, hist: Tensor, x: Tensor, mask_bias: Tensor, pe: Tensor) -> Tensor:
        """Attention for every step of a chunk, over ages ``0 .. A-1``.

        Args:
            hist: ``[B, A-1, dim]`` the newest ``A-1`` carried history entries (newest last),
                without PE.
            x: ``[B, T, dim]`` the chunk's new entries.
            mask_bias: ``[B, T, A]`` 0 where query t may attend to the entry of age a (position
                ``A - 1 + t - a`` of ``[hist ; x]``), else -inf.
            pe: ``[A, dim]`` positional table indexed by age.

        Returns:
            ``[B, T, dim]``.
        """
        B, T, _ = x.shape
        A = pe.shape[0]
        L = A - 1 + T
        nh, hd = self.heads, self.head_dim
        # history and chunk projected apart (no input gradient is formed for the history), each
        # head-major [B, h, L, hd] after one copy
        k, v = (torch.cat([F.linear(part, w).view(B, -1, nh, hd).transpose(1, 2)
                           for part in (hist, x)], 2)
                for w in (self.k_proj.weight, self.v_proj.weight))
        q = F.linear(x + pe[0], self.q_proj.weight, self.q_proj.bias) / math.sqrt(hd)
        q = q.view(B, T, nh, hd).transpose(1, 2)  # [B, h, T, hd]
        # the age axis runs oldest first below (column c holds age A-1-c): then query t's band
        # of [hist ; x] is positions t .. t+A-1, a diagonal that a pad and a reshape extract
        pe_old_first = pe.flip(0)
        k_pe = (pe_old_first @ self.k_proj.weight.T).view(A, nh, hd).permute(1, 2, 0)  # [h, hd, A]
        v_pe = (pe_old_first @ self.v_proj.weight.T).view(A, nh, hd).transpose(0, 1)  # [h, A, hd]
        # the positional terms are shared by every row: one matmul per head over all B*T queries
        q_heads = q.transpose(0, 1).reshape(nh, B * T, hd)
        scores = _band(q @ k.transpose(-1, -2), A)
        scores = scores + (q_heads @ k_pe).view(nh, B, T, A).transpose(0, 1)
        p = torch.softmax(scores + mask_bias.flip(-1)[:, None], dim=-1)  # [B, h, T, A]
        p_pe = (p.transpose(0, 1).reshape(nh, B * T, A) @ v_pe).view(nh, B, T, hd)
        out = _unband(p, L) @ v + p_pe.transpose(0, 1)  # [B, h, T, hd]
        return self.out_proj(out.transpose(1, 2).flatten(-2) + self.v_proj.bias)


def _band(s: Tensor, width: int) -> Tensor:
    """``[.., T, L] -> [.., T, width]`` with ``out[t, c] = s[t, t + c]`` (needs L >= T-1+width)."""
    *lead, T, L = s.shape
    return F.pad(s.flatten(-2), (0, T)).view(*lead, T, L + 1)[..., :width]


def _unband(p: Tensor, length: int) -> Tensor:
    """The inverse of :func:`_band`: ``[.., T, width] -> [.., T, length]``, zeros off the band."""
    *lead, T, width = p.shape
    flat = F.pad(p, (0, length + 1 - width)).flatten(-2)
    return flat[..., :T * length].view(*lead, T, length)


class GroqLoco(nn.Module):
    """The GRoQ-LoCO network (see the module docstring)."""

    def __init__(self, config: GroqLocoConfig) -> None:
        super().__init__()
        self.config = c = config
        self.encoder = nn.Sequential(nn.Linear(c.obs_dim, c.emb_dim), nn.ELU(),
                                     nn.LayerNorm(c.emb_dim))
        self.obs_attention = SingleQueryAttention(c.emb_dim, c.heads)
        self.gru = nn.GRU(2 * c.emb_dim, c.gru_hidden, batch_first=True)
        self.gru_attention = SingleQueryAttention(c.gru_hidden, c.heads)
        layers: list[nn.Module] = []
        width = c.emb_dim + 2 * c.gru_hidden
        for _ in range(c.mlp_layers):
            layers += [nn.Linear(width, c.mlp_hidden), nn.ELU()]
            width = c.mlp_hidden
        layers.append(nn.Linear(width, c.action_dim))
        self.head = nn.Sequential(*layers)
        self.register_buffer("pe_obs", sinusoidal_table(c.window, c.emb_dim, c.pe_base),
                             persistent=False)
        self.register_buffer("pe_gru", sinusoidal_table(c.window, c.gru_hidden, c.pe_base),
                             persistent=False)

    @property
    def window(self) -> int:
        return self.config.window

    def initial_state(self, batch: int, device: Any = None) -> ChunkState:
        """Empty histories and a zero GRU state for ``batch`` rows."""
        c = self.config
        dev = device if device is not None else self.pe_obs.device
        return ChunkState(
            obs_hist=torch.zeros(batch, c.window, c.emb_dim, device=dev),
            gru_hist=torch.zeros(batch, c.window, c.gru_hidden, device=dev),
            valid=torch.zeros(batch, c.window, dtype=torch.bool, device=dev),
            h=torch.zeros(batch, c.gru_hidden, device=dev),
        )

    def _gru(self, x: Tensor, h: Tensor, reset: Tensor) -> tuple[Tensor, Tensor]:
        """GRU over the chunk; ``reset[:, t]`` zeroes the state before step t."""
        if not bool(reset[:, 1:].any()):
            h0 = h * (~reset[:, 0]).to(h.dtype)[:, None]
            g, h_last = self.gru(x, h0[None])
            return g, h_last[0]
        # an episode starts inside the chunk (``chunks`` loader mode): input gates for the whole
        # chunk in one matmul, then the recurrence with per-row resets
        w_ih, w_hh = self.gru.weight_ih_l0, self.gru.weight_hh_l0
        b_ih, b_hh = self.gru.bias_ih_l0, self.gru.bias_hh_l0
        gates_x = torch.nn.functional.linear(x, w_ih, b_ih)
        outs = []
        for t in range(x.shape[1]):
            h = h * (~reset[:, t]).to(h.dtype)[:, None]
            xr, xz, xn = gates_x[:, t].chunk(3, dim=-1)
            hr, hz, hn = torch.nn.functional.linear(h, w_hh, b_hh).chunk(3, dim=-1)
            r = torch.sigmoid(xr + hr)
            z = torch.sigmoid(xz + hz)
            n = torch.tanh(xn + r * hn)
            h = (1 - z) * n + z * h
            outs.append(h)
        return torch.stack(outs, dim=1), h

    def forward_chunk(
        self, obs: Tensor, state: ChunkState, reset: Tensor | None = None
    ) -> tuple[Tensor, ChunkState]:
        """Actions for a chunk of ``T`` steps and the state after it.

        Args:
            obs: ``[B, T, obs_dim]`` normalised observations.
            state: the state before the chunk (:meth:`initial_state` at an episode start).
            reset: ``[B, T]`` bool, true where an episode starts (histories emptied and GRU
                zeroed before that step), e.g. the loader's ``is_first``.

        Returns:
            ``([B, T, action_dim], state)`` — the state keeps its autograd graph; call
            :meth:`ChunkState.detach` to truncate BPTT.
        """
        B, T, _ = obs.shape
        W = self.window
        dev = obs.device
        if reset is None:
            reset = torch.zeros(B, T, dtype=torch.bool, device=dev)
        # sequence position of each row's latest reset at or before each query (0 if none)
        seq_pos = W + torch.arange(T, device=dev)
        start = torch.cummax(torch.where(reset, seq_pos, torch.zeros_like(seq_pos)), dim=1).values
        seq_valid = torch.cat([state.valid, torch.ones(B, T, dtype=torch.bool, device=dev)], 1)
        pos = seq_pos[:, None] - torch.arange(W, device=dev)[None, :]  # [T, W]
        key_ok = torch.gather(seq_valid, 1, pos.reshape(1, -1).expand(B, -1)).view(B, T, W)
        key_ok = key_ok & (pos[None] >= start[:, :, None])

        # ages no query can see (older than any valid entry) are dropped: exact, and it saves the
        # projections of empty history after an episode start or a warm-up reset
        ages = int(torch.nonzero(key_ok.any(1).any(0)).max()) + 1
        key_ok = key_ok[..., :ages]
        mask_bias = torch.zeros(key_ok.shape, dtype=obs.dtype, device=dev)
        mask_bias = mask_bias.masked_fill_(~key_ok, float("-inf"))
        keep = W - max(ages - 1, 0)  # history slots [keep, W) hold ages 1 .. ages-1 for t = 0
        e = self.encoder(obs)
        h1 = self.obs_attention.chunk(state.obs_hist[:, keep:], e, mask_bias, self.pe_obs[:ages])
        g, h_last = self._gru(torch.cat([e, h1], dim=-1), state.h, reset)
        h2 = self.gru_attention.chunk(state.gru_hist[:, keep:], g, mask_bias, self.pe_gru[:ages])
        actions = self.head(torch.cat([e, g, h2], dim=-1))

        seq_index = torch.arange(W + T, device=dev)
        new_valid = (seq_valid & (seq_index[None] >= start[:, -1:]))[:, -W:]
        new_state = ChunkState(
            obs_hist=torch.cat([state.obs_hist, e], 1)[:, -W:],
            gru_hist=torch.cat([state.gru_hist, g], 1)[:, -W:],
            valid=new_valid,
            h=h_last,
        )
        return actions, new_state

    def forward(self, obs: Tensor, reset: Tensor | None = None, chunk: int = 20) -> Tensor:
        """Actions for whole sequences ``[B, T, obs_dim]`` (no gradient truncation)."""
        state = self.initial_state(obs.shape[0], obs.device)
        outs = []
        for k in range(0, obs.shape[1], chunk):
            r = None if reset is None else reset[:, k : k + chunk]
            a, state = self.forward_chunk(obs[:, k : k + chunk], state, r)
            outs.append(a)
        return torch.cat(outs, dim=1)
