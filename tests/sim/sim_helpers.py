"""Helpers shared by the simulation tests (tests/sim/)."""

from __future__ import annotations

import pytest


def collect_interrupted(out, config, after: int = 1) -> None:
    """Collect ``config`` into ``out`` and stop (as Ctrl-C would) after ``after`` episodes."""
    from locodata.collect.collection import collect

    def stop(summary, result):
        if summary.episodes == after:
            raise KeyboardInterrupt

    with pytest.raises(KeyboardInterrupt):
        collect(out, config, workers=0, progress=stop)
