"""Fixtures of the reliability suite: small templates the fuzzers mutate, and the sandbox.

Templates are built once per session and never modified (cases copy them). Case counts are
scaled by ``LOCODATA_FUZZ_SCALE`` (default 1: the CI sizes, >= 1,000 cases in total).
"""

from __future__ import annotations

from pathlib import Path

import pytest
from rel_sandbox import Sandbox
from rel_templates import (
    build_dataset_template,
    build_lerobot_template,
    build_mcap_templates,
    build_rosbag_template,
    build_spec_templates,
)


def pytest_terminal_summary(terminalreporter):
    import json
    import os

    from rel_settings import COUNTS, total_cases

    if not COUNTS:
        return
    terminalreporter.write_line(f"reliability fuzz cases: {total_cases()} "
                                f"{json.dumps(COUNTS, sort_keys=True)}")
    path = os.environ.get("LOCODATA_FUZZ_COUNT_FILE")
    if path:
        with open(path, "w") as f:
            json.dump({"total": total_cases(), "by_reader": COUNTS}, f)


@pytest.fixture(scope="session")
def sandbox():
    """One worker process for every fuzz case of the session (restarted after a hang)."""
    with Sandbox(timeout=60) as sb:
        yield sb


@pytest.fixture(scope="session")
def templates_root(tmp_path_factory) -> Path:
    return tmp_path_factory.mktemp("reliability-templates")


@pytest.fixture(scope="session")
def dataset_template(templates_root):
    return build_dataset_template(templates_root / "dataset")


@pytest.fixture(scope="session")
def lerobot_template(templates_root, dataset_template):
    return build_lerobot_template(dataset_template.root, templates_root / "lerobot")


@pytest.fixture(scope="session")
def mcap_templates(templates_root, dataset_template):
    return build_mcap_templates(dataset_template.root, templates_root / "mcap")


@pytest.fixture(scope="session")
def rosbag_template(templates_root):
    return build_rosbag_template(templates_root / "rosbag")


@pytest.fixture(scope="session")
def spec_templates(templates_root):
    return build_spec_templates(templates_root / "specs")
