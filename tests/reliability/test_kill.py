"""SIGKILL at random points of `locodata collect`, `compose --materialize`, `convert` and
`publish`: the target is absent, complete, or resumable to complete; datasets that existed
before are never changed; after re-running (``--resume`` for collect) it validates and holds
exactly what an uninterrupted run writes. CI kills each command at a few filesystem events
chosen at random (seeded); benchmarks/soak.py kills each at >= 20 points and at random times.
"""

from __future__ import annotations

import random

import pytest
from rel_kill import check_kill_point, reference_run
from rel_scenarios import build_sources, scenarios

#: Kill points per scenario in CI (soak mode: see benchmarks/soak.py).
CI_POINTS = {"collect": 1, "compose": 1, "convert_to_lerobot": 1, "convert_from_lerobot": 1,
             "publish": 1, "compose_overwrite": 1, "publish_update": 1}


@pytest.fixture(scope="module")
def kill_sources(tmp_path_factory):
    root = tmp_path_factory.mktemp("kill-sources")
    built = build_sources(root)
    return scenarios(built)


def pick_points(name: str, events: int, n: int) -> list[int]:
    """``n`` event indices spread over the run: one drawn from each of ``n`` equal slices."""
    rng = random.Random(name)
    edges = [1 + (events * i) // n for i in range(n + 1)]
    return [rng.randrange(lo, max(lo + 1, hi)) for lo, hi in zip(edges, edges[1:], strict=False)]


@pytest.mark.parametrize("name", sorted(CI_POINTS))
def test_sigkill_points(kill_sources, tmp_path, name):
    sc = kill_sources[name]
    events = reference_run(sc, tmp_path / "w")
    assert events > 5
    results = [check_kill_point(sc, tmp_path / "w", kill_at=k)
               for k in pick_points(name, events, CI_POINTS[name])]
    assert all(r["killed"] for r in results), results
    assert all(not r["leftovers"] for r in results), results
