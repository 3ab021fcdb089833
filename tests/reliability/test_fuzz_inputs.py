"""Fuzzing the other readers: LeRobot and MCAP imports, rosbag2 recordings through a topic
mapping, RobotSpec and setting spec files, and the converters' mapping files.

Imports must end in success (with an output that validates) or a LocoDataError naming a file,
leaving nothing at the target; spec readers must end in a value or a LocoDataError.
"""

from __future__ import annotations

import pytest
from hypothesis import given
from rel_fuzz import case_strategy, run_import_case, run_spec_case
from rel_settings import COUNTS, fuzz_settings, record

SPEC_READERS = {
    "robot_spec": [("robot.json", "load_robot_spec"), ("robot.yaml", "load_robot_spec")],
    "setting_spec": [("setting.yaml", "load_setting"), ("setting.json", "load_setting")],
    "mapping_files": [("lerobot_mapping.yaml", "load_lerobot_mapping"),
                      ("mcap_mapping.yaml", "load_mcap_mapping")],
}


@pytest.fixture(scope="module")
def work(tmp_path_factory):
    return tmp_path_factory.mktemp("fuzz-inputs")


@pytest.mark.parametrize("reader", sorted(SPEC_READERS))
def test_fuzz_spec_files(sandbox, spec_templates, work, reader):
    pairs = SPEC_READERS[reader]
    for name, target in pairs:  # the templates themselves are accepted
        out = sandbox.run(f"rel_targets:{target}", str(spec_templates[name].root / name))
        assert out.status == "ok", out.describe()
    names = [n for n, _ in pairs]

    @fuzz_settings(reader)
    @given(case=case_strategy(names))
    def run(case):
        target = dict(pairs)[case.file]
        record(reader, run_spec_case(sandbox, spec_templates[case.file], work, case, target))

    run()
    assert COUNTS[reader].get("error", 0) > 0


@pytest.mark.parametrize("kind", ["ours", "plain"])
def test_fuzz_lerobot_import(sandbox, lerobot_template, work, kind):
    template = lerobot_template[kind]
    base = sandbox.run("rel_targets:import_lerobot", str(template.root), str(work / kind),
                       template.extra.get("mapping"))
    assert base.status == "ok" and not base.value["errors"], base.describe()

    @fuzz_settings("lerobot", n=80)
    @given(case=case_strategy(template.files))
    def run(case):
        record("lerobot", run_import_case(sandbox, template, work, case, "import_lerobot"))

    run()


@pytest.mark.parametrize("profile", ["json", "ros2"])
def test_fuzz_mcap_import(sandbox, mcap_templates, work, profile):
    template = mcap_templates[profile]
    base = sandbox.run("rel_targets:import_mcap", str(template.root / template.entry),
                       str(work / f"base-{profile}"), None)
    assert base.status == "ok" and not base.value["errors"], base.describe()

    @fuzz_settings("mcap", n=80)
    @given(case=case_strategy(template.files))
    def run(case):
        record("mcap", run_import_case(sandbox, template, work, case, "import_mcap"))

    run()


def test_fuzz_rosbag_import(sandbox, rosbag_template, work):
    t = rosbag_template
    base = sandbox.run("rel_targets:import_mcap", str(t.root / t.entry), str(work / "base-bag"),
                       str(t.root / t.extra["mapping"]))
    assert base.status == "ok" and not base.value["errors"], base.describe()

    @fuzz_settings("rosbag")
    @given(case=case_strategy(t.files))
    def run(case):
        record("rosbag", run_import_case(sandbox, t, work, case, "import_mcap"))

    run()
