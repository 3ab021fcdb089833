"""Collecting expert demonstrations in MuJoCo: ``locodata collect`` as a library.

Example:
    >>> from locodata.collect import collect
    >>> summary = collect("pool/", "go1,b2", "flat,stairs:0.13", episodes=4)   # doctest: +SKIP
"""

from __future__ import annotations

from locodata.collect.collection import collect
from locodata.collect.config import CollectConfig, CollectError, ResumeMismatchError
from locodata.collect.summary import CollectSummary

__all__ = ["CollectConfig", "CollectError", "CollectSummary", "ResumeMismatchError", "collect"]
