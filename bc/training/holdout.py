"""Offline metrics of a trained model on held-out episodes.

Example:
    >>> mse = action_mse(model, val_ds, "groq57", stats)        # doctest: +SKIP
    >>> base = mean_action_mse(val_ds, train_mean_action)       # doctest: +SKIP
"""

from __future__ import annotations

from typing import Any

import numpy as np
import torch

from locodata.bc.training.network import GroqLoco
from locodata.dataset.loader import Loader
from locodata.format.layouts import Layout


@torch.no_grad()
def action_mse(
    model: GroqLoco,
    ds: Any,
    layout: str | Layout,
    stats: dict[str, Any],
    *,
    chunk: int = 20,
    batch_size: int = 64,
) -> float:
    """Mean squared action error over every valid frame and action dimension of ``ds``.

    The state runs through each whole episode (as when the policy is deployed), observations
    normalised with the training ``stats``.
    """

    loader = Loader(ds, layout=layout, batch_size=batch_size, mode="episodes",
                    normalize=True, stats=stats, shuffle=False)
    total, count = 0.0, 0
    model.eval()
    for b in loader:
        pred = model(torch.from_numpy(b.obs), torch.from_numpy(b.is_first), chunk=chunk)
        err = ((pred - torch.from_numpy(b.action)) ** 2).sum(-1)
        m = torch.from_numpy(b.mask)
        total += float((err * m).sum())
        count += int(m.sum()) * b.action.shape[-1]
    model.train()
    return total / max(count, 1)


def mean_action_mse(ds: Any, mean_action: np.ndarray) -> float:
    """The same error for the constant prediction ``mean_action`` (the baseline to beat)."""
    cols, _ = ds.columns(["action"])
    ds.release()
    act = cols["action"].astype(np.float64)
    return float(((act - np.asarray(mean_action, np.float64)) ** 2).mean())
