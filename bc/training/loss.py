"""The paper's adaptive loss: a Cauchy-style robust loss with a learnable scale per action dim.

For residual ``r = â - a`` in dimension ``j``::

    l_j = exp(-log σ_j) · δ² · log(1 + (r / δ)²) + log σ_j

with ``δ = 0.5`` fixed and ``log σ`` learned. The batch loss is the masked mean of ``l`` over the
valid (step, dimension) entries. A joint whose residuals stay large gets a larger σ and so less
weight; the ``+ log σ`` term keeps σ from growing without bound.
At its optimum σ_j equals the mean of ``δ² · log(1 + (r / δ)²)``, about the mean squared
residual when ``|r| ≪ δ``: σ is a squared scale (σ = 0.01 means an RMS residual near 0.1).

Example:
    >>> import torch
    >>> loss_fn = AdaptiveLoss(action_dim=12)
    >>> pred, target = torch.zeros(2, 5, 12), torch.zeros(2, 5, 12)
    >>> float(loss_fn(pred, target, torch.ones(2, 5, dtype=torch.bool)))
    0.0
"""

from __future__ import annotations

import torch
from torch import Tensor, nn


class AdaptiveLoss(nn.Module):
    """Adaptive robust loss with per-dimension learnable ``log σ`` (initialised to 0)."""

    def __init__(self, action_dim: int, delta: float = 0.5) -> None:
        super().__init__()
        self.delta = float(delta)
        self.log_sigma = nn.Parameter(torch.zeros(action_dim))

    @property
    def sigma(self) -> Tensor:
        """σ per action dimension (detached)."""
        return self.log_sigma.detach().exp()

    def elementwise(self, pred: Tensor, target: Tensor) -> Tensor:
        """``l`` for every entry, same shape as ``pred``."""
        d2 = self.delta**2
        robust = d2 * torch.log1p(((pred - target) / self.delta) ** 2)
        return torch.exp(-self.log_sigma) * robust + self.log_sigma

    def forward(self, pred: Tensor, target: Tensor, mask: Tensor | None = None) -> Tensor:
        """Masked mean over valid steps and all dimensions.

        Args:
            pred, target: ``[..., A]``.
            mask: ``[...]`` bool, true on valid steps (None: all valid).
        """
        per = self.elementwise(pred, target)
        if mask is None:
            return per.mean()
        m = mask.to(per.dtype)
        count = m.sum() * per.shape[-1]
        return (per * m[..., None]).sum() / count.clamp_min(1.0)
