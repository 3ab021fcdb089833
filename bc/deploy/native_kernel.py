"""The compiled (numba) single step of a GRoQ-LoCO policy: the same algebra as
:class:`~locodata.bc.deploy.step.PolicyStep`, one call for all environments, no allocation per step.

The histories are ring buffers: step ``c`` of an episode (``count == c`` before it) writes its
entry into slot ``c % W``; the entry of age ``a`` sits in slot ``(c - a) % W``, so nothing is
shifted. Entries older than the episode are skipped (the graph's mask gives them weight 0).

Attention keeps the model's own projections (the query ``W_q`` then, per head, ``K_hᵀ``;
per head ``V_h`` then ``W_o``) rather than :class:`PolicyStep`'s folded ``d x heads·d``
products: at batch 1 without per-operation costs, half the weight bytes and multiply-adds win.

All weights live in one flat float32 vector ``params``; ``offs[k]`` is where array ``k`` of
:data:`locodata.bc.deploy.native.ARRAYS` (then the head's weight/bias pairs) starts. ``dims`` holds
``D, E, G, W, heads_obs, heads_gru, n_head`` then each head layer's ``(n_in, n_out)``.
"""

from __future__ import annotations

import numba
import numpy as np

#: the fixed arrays in ``params``, in order (the head's layers follow: ``w0, b0, w1, b1, ...``)
ARRAYS = ("obs_shift", "w_enc", "b_enc", "ln_w", "ln_b", "ln_eps",
          "oa_w_q", "oa_b_q", "oa_k", "oa_v", "oa_w_o", "oa_b_o", "oa_pe",
          "w_gru_x", "b_gru_x", "w_gru_h", "b_gru_h",
          "ga_w_q", "ga_b_q", "ga_k", "ga_v", "ga_w_o", "ga_b_o", "ga_pe")
N_FIXED = len(ARRAYS)
N_DIMS = 7

# reassociation lets the dot products vectorise; the result differs from torch's by float32
# rounding only (tested to 1e-5 over 500 steps)
_FAST = {"reassoc", "contract", "nsz"}


@numba.njit(cache=True, fastmath=_FAST, inline="always")
def _gemv(x, w, b, out):
    """``out = b + x @ w`` for ``w [n_in, n_out]`` (row-major: the inner loop is contiguous)."""
    for j in range(w.shape[1]):
        out[j] = b[j]
    _add_xw(x, w, out)


@numba.njit(cache=True, fastmath=_FAST, inline="always")
def _matvec(x, w, out):
    """``out = x @ w``."""
    for j in range(w.shape[1]):
        out[j] = 0.0
    _add_xw(x, w, out)


@numba.njit(cache=True, fastmath=_FAST, inline="always")
def _add_xw(x, w, out):
    n_in, n_out = w.shape
    for i in range(n_in):
        xi = x[i]
        for j in range(n_out):
            out[j] += xi * w[i, j]


@numba.njit(cache=True, fastmath=_FAST, inline="always")
def _elu(x):
    for j in range(x.shape[0]):
        if x[j] <= 0:  # exp - 1 (not expm1, 3x slower here) is within 1e-7 of it
            x[j] = np.exp(x[j]) - np.float32(1.0)


@numba.njit(cache=True, fastmath=_FAST, inline="always")
def _gather(hist, pe, slot, valid, full):
    """``full[a] = hist[entry of age a] + PE(a)`` for the ``valid`` newest entries."""
    W, d = hist.shape
    for a in range(valid):
        j = slot - a
        if j < 0:
            j += W
        for k in range(d):
            full[a, k] = hist[j, k] + pe[a, k]


@numba.njit(cache=True, fastmath=_FAST, inline="always")
def _scores(q, full, valid, p):
    """``p[h, a] = q_h · full[a]``."""
    d = full.shape[1]
    for h in range(p.shape[0]):
        qh = q[h * d:(h + 1) * d]
        for a in range(valid):
            s = np.float32(0.0)
            for k in range(d):
                s += qh[k] * full[a, k]
            p[h, a] = s


@numba.njit(cache=True, fastmath=_FAST, inline="always")
def _softmax_rows(p, valid):
    for h in range(p.shape[0]):
        best = p[h, 0]
        for a in range(1, valid):
            best = max(best, p[h, a])
        total = np.float32(0.0)
        for a in range(valid):
            p[h, a] = np.exp(p[h, a] - best)
            total += p[h, a]
        inv = np.float32(1.0) / total
        for a in range(valid):
            p[h, a] *= inv


@numba.njit(cache=True, fastmath=_FAST, inline="always")
def _weighted_sum(p, full, valid, u):
    """``u_h = Σ_a p[h, a] full[a]``."""
    d = full.shape[1]
    for h in range(p.shape[0]):
        uh = u[h * d:(h + 1) * d]
        for k in range(d):
            uh[k] = 0.0
        for a in range(valid):
            pa = p[h, a]
            for k in range(d):
                uh[k] += pa * full[a, k]


@numba.njit(cache=True, fastmath=_FAST, inline="always")
def _attend(x, hist, slot, valid, w_q, b_q, k, v, w_o, b_o, pe, small, q, full, p, u, out):
    """Single-query attention of one block; ``x`` is already in ``hist[slot]``.

    ``k [heads, hd, d]`` (scaled by 1/sqrt(hd)), ``v [heads, d, hd]``; scratch ``small`` holds
    ``heads·hd`` floats, ``q`` and ``u`` ``heads·d``, ``p [heads, W]``.
    """
    heads, hd, d = k.shape
    _gemv(x, w_q, b_q, small)  # per-head queries (PE(0) folded into b_q)
    for h in range(heads):  # into key space: q_h · K_h (x_j + PE) = (K_hᵀ q_h) · (x_j + PE)
        _matvec(small[h * hd:(h + 1) * hd], k[h], q[h * d:(h + 1) * d])
    _gather(hist, pe, slot, valid, full)
    _scores(q, full, valid, p)
    _softmax_rows(p, valid)
    _weighted_sum(p, full, valid, u)
    for h in range(heads):  # values of the weighted sums (the value bias is folded into b_o)
        _matvec(u[h * d:(h + 1) * d], v[h], small[h * hd:(h + 1) * hd])
    _gemv(small, w_o, b_o, out)


@numba.njit(cache=True)
def _all_finite(x):
    for n in range(x.shape[0]):
        for i in range(x.shape[1]):
            if not np.isfinite(x[n, i]):
                return False
    return True


@numba.njit(cache=True, fastmath=_FAST, nogil=True)
def step_kernel(obs, params, offs, dims, obs_hist, gru_hist, count, action, work):
    """One step for every row of ``obs [N, D]``; updates the state in place, writes ``action``.

    ``work`` is scratch space of at least :func:`work_size` floats. Returns False, and changes
    nothing, when ``obs`` holds a NaN or inf (it would stay in the state all episode).
    """
    if not _all_finite(obs):
        return False
    D, E, G, W, heads_o, heads_g, n_head = dims[0], dims[1], dims[2], dims[3], dims[4], \
        dims[5], dims[6]

    def arr(k, size):
        return params[offs[k]:offs[k] + size]

    shift = arr(0, D)
    w_enc = arr(1, D * E).reshape((D, E))
    b_enc, ln_w, ln_b = arr(2, E), arr(3, E), arr(4, E)
    ln_eps = params[offs[5]]
    hd_o, hd_g = E // heads_o, G // heads_g
    oa_w_q = arr(6, E * E).reshape((E, E))
    oa_b_q = arr(7, E)
    oa_k = arr(8, E * E).reshape((heads_o, hd_o, E))
    oa_v = arr(9, E * E).reshape((heads_o, E, hd_o))
    oa_w_o = arr(10, E * E).reshape((E, E))
    oa_b_o = arr(11, E)
    oa_pe = arr(12, W * E).reshape((W, E))
    X = 2 * E + G
    w_gru_x = arr(13, 2 * E * 3 * G).reshape((2 * E, 3 * G))  # [e; h1] -> [r, z, n] (torch)
    b_gru_x = arr(14, 3 * G)
    w_gru_h = arr(15, G * 3 * G).reshape((G, 3 * G))  # h -> [r, z, n]
    b_gru_h = arr(16, 3 * G)
    ga_w_q = arr(17, G * G).reshape((G, G))
    ga_b_q = arr(18, G)
    ga_k = arr(19, G * G).reshape((heads_g, hd_g, G))
    ga_v = arr(20, G * G).reshape((heads_g, G, hd_g))
    ga_w_o = arr(21, G * G).reshape((G, G))
    ga_b_o = arr(22, G)
    ga_pe = arr(23, W * G).reshape((W, G))

    widest = max(E, G)
    pos = 0
    x0 = work[pos:pos + D]
    pos += D
    e = work[pos:pos + E]
    pos += E
    cat = work[pos:pos + X]  # [e; h1; h_prev], then the head's input [e; h; h2]
    pos += X
    gates_x = work[pos:pos + 3 * G]
    pos += 3 * G
    gates_h = work[pos:pos + 3 * G]
    pos += 3 * G
    q = work[pos:pos + heads_o * E + heads_g * G]
    pos += heads_o * E + heads_g * G
    full_o = work[pos:pos + W * E].reshape((W, E))  # the two blocks' entries + PE, by age
    full_g = work[pos:pos + W * G].reshape((W, G))
    pos += W * widest
    p_o = work[pos:pos + heads_o * W].reshape((heads_o, W))
    p_g = work[pos:pos + heads_g * W].reshape((heads_g, W))
    pos += max(heads_o, heads_g) * W
    u = work[pos:pos + heads_o * E + heads_g * G]
    pos += heads_o * E + heads_g * G
    h = work[pos:pos + G]
    pos += G
    h2 = work[pos:pos + G]
    pos += G
    head_x = work[pos:pos + 2 * E + 2 * G]
    pos += 2 * E + 2 * G
    small = work[pos:pos + widest]
    pos += widest
    ping = work[pos:]

    for n in range(obs.shape[0]):
        c = count[n]
        slot = c % W
        valid = min(c + 1, W)
        # encoder: LayerNorm(ELU((obs - mean) @ (W / std) + b))
        for i in range(D):
            x0[i] = obs[n, i] - shift[i]
        _gemv(x0, w_enc, b_enc, e)
        _elu(e)
        mean = np.float32(0.0)
        for j in range(E):
            mean += e[j]
        mean /= E
        var = np.float32(0.0)
        for j in range(E):
            var += (e[j] - mean) * (e[j] - mean)
        var /= E
        inv = np.float32(1.0) / np.sqrt(var + ln_eps)
        for j in range(E):
            e[j] = (e[j] - mean) * inv * ln_w[j] + ln_b[j]
        hist_o = obs_hist[n]
        for j in range(E):
            hist_o[slot, j] = e[j]
        # previous GRU state: the newest GRU-history entry (zero at the episode start)
        hist_g = gru_hist[n]
        prev = slot - 1 if slot > 0 else W - 1
        for j in range(E):
            cat[j] = e[j]
        for j in range(G):
            cat[2 * E + j] = hist_g[prev, j] if c > 0 else np.float32(0.0)
        _attend(e, hist_o, slot, valid, oa_w_q, oa_b_q, oa_k, oa_v, oa_w_o, oa_b_o, oa_pe,
                small[:E], q[:heads_o * E], full_o, p_o, u[:heads_o * E], cat[E:2 * E])
        _gemv(cat[:2 * E], w_gru_x, b_gru_x, gates_x)
        _gemv(cat[2 * E:], w_gru_h, b_gru_h, gates_h)
        for j in range(G):
            r = np.float32(1.0) / (np.float32(1.0) + np.exp(-(gates_x[j] + gates_h[j])))
            z = np.float32(1.0) / (np.float32(1.0) + np.exp(-(gates_x[G + j] + gates_h[G + j])))
            nj = np.tanh(gates_x[2 * G + j] + r * gates_h[2 * G + j])
            h[j] = nj + z * (cat[2 * E + j] - nj)
            hist_g[slot, j] = h[j]
        _attend(h, hist_g, slot, valid, ga_w_q, ga_b_q, ga_k, ga_v, ga_w_o, ga_b_o, ga_pe,
                small[:G], q[:heads_g * G], full_g, p_g, u[:heads_g * G], h2)
        for j in range(E):
            head_x[j] = e[j]
        for j in range(G):
            head_x[E + j] = h[j]
            head_x[E + G + j] = h2[j]
        # MLP head, ELU between layers; ping-pong halves of the scratch space
        src = head_x[:E + 2 * G]
        half = ping.shape[0] // 2
        for layer in range(n_head):
            n_in, n_out = dims[N_DIMS + 2 * layer], dims[N_DIMS + 2 * layer + 1]
            k = N_FIXED + 2 * layer
            w = params[offs[k]:offs[k] + n_in * n_out].reshape((n_in, n_out))
            b = params[offs[k + 1]:offs[k + 1] + n_out]
            if layer == n_head - 1:
                _gemv(src, w, b, action[n])
            else:
                dst = ping[(layer % 2) * half:(layer % 2) * half + n_out]
                _gemv(src, w, b, dst)
                _elu(dst)
                src = dst
        count[n] = c + 1
    return True


def work_size(dims: np.ndarray) -> int:
    """Scratch floats :func:`step_kernel` needs for these ``dims``."""
    D, E, G, W, heads_o, heads_g, n_head = (int(v) for v in dims[:N_DIMS])
    widest_layer = max([int(dims[N_DIMS + 2 * i + 1]) for i in range(n_head)] + [1])
    return (D + E + (2 * E + G) + 6 * G + 2 * (heads_o * E + heads_g * G) + W * max(E, G)
            + max(heads_o, heads_g) * W
            + 2 * G + 2 * E + 2 * G + max(E, G) + 2 * widest_layer)
