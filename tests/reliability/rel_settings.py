"""Hypothesis settings of the reliability suite and the CI case counts.

CI runs derandomised (a fixed, reproducible set of cases); ``LOCODATA_FUZZ_SCALE`` multiplies
the counts and ``LOCODATA_FUZZ_RANDOM=1`` draws fresh cases (what benchmarks/soak.py does).
"""

from __future__ import annotations

import math
import os

from hypothesis import HealthCheck, settings

SCALE = float(os.environ.get("LOCODATA_FUZZ_SCALE", "1"))
RANDOM = os.environ.get("LOCODATA_FUZZ_RANDOM", "") == "1"

#: CI case counts per reader (sum: 1,040).
CI_CASES = {
    "dataset": 420,
    "robot_spec": 80,
    "setting_spec": 60,
    "mapping_files": 80,
    "lerobot": 160,
    "mcap": 160,
    "rosbag": 80,
}


def fuzz_settings(reader: str, n: int | None = None) -> settings:
    """Settings for ``reader``'s fuzz test: its CI count times the scale."""
    count = max(1, math.ceil((n if n is not None else CI_CASES[reader]) * SCALE))
    return settings(max_examples=count, derandomize=not RANDOM, database=None, deadline=None,
                    suppress_health_check=list(HealthCheck), print_blob=True)


#: Cases run in this test process per reader and outcome status (reported at the end of the run).
COUNTS: dict[str, dict[str, int]] = {}


def record(reader: str, status: str) -> None:
    by_status = COUNTS.setdefault(reader, {})
    by_status[status] = by_status.get(status, 0) + 1


def total_cases() -> int:
    return sum(sum(v.values()) for v in COUNTS.values())
