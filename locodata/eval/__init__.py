"""Closed-loop evaluation of a policy (or an expert) on robots × terrains, tables and plots.

Example:
    >>> from locodata.eval import evaluate
    >>> res = evaluate("runs/a", "b1,go1", "flat,stairs:0.13", episodes=3)   # doctest: +SKIP
"""

from __future__ import annotations

from locodata.eval.evaluate import EvalError, evaluate
from locodata.eval.results import EvalResults

__all__ = ["EvalError", "EvalResults", "evaluate"]
