"""Closed-loop evaluation of a policy (or an expert) on robots × terrains, tables and plots.

Example:
    >>> from locodata.eval import EvalConfig, evaluate
    >>> cfg = EvalConfig.build("runs/a", "b1,go1", "flat", episodes=3)  # doctest: +SKIP
    >>> res = evaluate(cfg)                                              # doctest: +SKIP
"""

from __future__ import annotations

from locodata.eval.config import EvalConfig, EvalError
from locodata.eval.evaluate import evaluate
from locodata.eval.results import EvalResults

__all__ = ["EvalConfig", "EvalError", "EvalResults", "evaluate"]
