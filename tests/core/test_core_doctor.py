"""The data doctor finds each hazard seeded into a clean dataset, and nothing on clean data."""

from __future__ import annotations

import json
from collections.abc import Callable

import numpy as np
import pytest
from core_helpers import rewrite_shard, set_column

from locodata import robots
from locodata.cli import main
from locodata.dataset.doctor import doctor
from locodata.dataset.synthetic import synthetic_episode
from locodata.dataset.writer import DatasetWriter
from locodata.format.features import OPTIONAL_FEATURES
from locodata.format.terrain import TerrainSpec

ROBOTS = ("go1", "aliengo", "b2")
Edit = Callable[[str, int, dict[str, np.ndarray]], None]


def write_pool(root, edit: Edit | None = None, *, episodes: int = 3, length: int = 60):
    """A clean pool (3 robots × flat, ``episodes`` each); ``edit(robot, i, arrays)`` seeds."""
    rng = np.random.default_rng(0)
    specs = [robots.get(r) for r in ROBOTS]
    feats = {n: OPTIONAL_FEATURES[n] for n in ("action_applied", "base_lin_vel")}
    with DatasetWriter(root, fps=50.0, robots=specs, features=feats) as w:
        for spec in specs:
            terrain = TerrainSpec.parse("flat")
            for i in range(episodes):
                a = synthetic_episode(spec, terrain, length, rng, privileged=True)
                a = {k: a[k] for k in (*feats, "joint_pos", "joint_vel", "projected_gravity",
                                       "base_ang_vel", "command", "action")}
                a["base_ang_vel"][:, 2] = rng.normal(0, 0.05, length)  # a turning trunk
                ok = True
                if edit is not None:
                    ok = edit(spec.id, i, a) is not False
                w.begin_episode(robot_id=spec.id, terrain=terrain, expert="synthetic",
                                command=a["command"][0], seed=i)
                w.add_steps(**a)
                w.end_episode(success=ok, termination="time_limit")
    return root


def checks(report) -> set[tuple[str, str]]:
    return {(f.check, f.severity) for f in report.findings}


def test_a_clean_pool_has_no_finding(tmp_path):
    report = doctor(write_pool(tmp_path / "clean"))
    assert report.findings == [] and report.ok
    assert [(g.robot, g.episodes, g.successes) for g in report.groups] == [
        ("go1", 3, 3), ("aliengo", 3, 3), ("b2", 3, 3)]


def _on(robot: str, episode: int, change: Callable[[dict[str, np.ndarray]], None]) -> Edit:
    def edit(rid: str, i: int, a: dict[str, np.ndarray]):
        if (rid, i) == (robot, episode):
            change(a)
    return edit


def _gravity(a):
    a["projected_gravity"] *= 9.81


def _degrees(a):
    a["joint_pos"] = np.degrees(a["joint_pos"])


def _swap_hip_knee(a):
    a["joint_pos"] = a["joint_pos"].reshape(-1, 4, 3)[:, :, [0, 2, 1]].reshape(-1, 12)


def _beyond_limits(a):
    a["joint_pos"][:, 2] -= 2.0


def _dead_sensor(a):
    a["joint_vel"][:, 5] = 0.0


def _saturated(a):
    a["action_applied"][:, :4] = 20.0


def _jump(a):
    a["action"][30] += 15.0


def _teleport(a):
    a["joint_pos"][30, 1] += 3.0  # one glitch frame


@pytest.mark.parametrize("edit, expected", [
    (_on("aliengo", 0, _gravity), ("gravity_norm", "error")),
    (_on("b2", 2, _degrees), ("joint_units", "error")),
    (lambda rid, i, a: _swap_hip_knee(a) if rid == "b2" else None, ("joint_order", "error")),
    (_on("go1", 0, _beyond_limits), ("joint_limits", "warning")),
    (lambda rid, i, a: _dead_sensor(a) if rid == "aliengo" else None,
     ("constant_dimension", "warning")),
    (_on("b2", 1, _saturated), ("action_saturation", "warning")),
    (_on("go1", 2, _jump), ("action_jump", "warning")),
    (_on("aliengo", 1, _teleport), ("joint_teleport", "warning")),
    (lambda rid, i, a: False if rid == "go1" else None, ("no_success", "info")),
])
def test_each_seeded_hazard_is_found(tmp_path, edit, expected):
    report = doctor(write_pool(tmp_path / "pool", edit))
    assert expected in checks(report), [str(f) for f in report.findings]
    assert report.ok == (expected[1] != "error")
    found = next(f for f in report.findings if f.check == expected[0])
    assert found.hint and found.robot in ROBOTS


def test_non_finite_values_written_around_the_writer_are_found(tmp_path):
    root = write_pool(tmp_path / "nan")

    def poison(table):
        values = np.stack(table["joint_vel"].to_numpy(zero_copy_only=False))
        values[10, 3] = np.nan
        return set_column(table, "joint_vel", list(values))

    rewrite_shard(root, 0, poison)
    report = doctor(root)
    assert ("non_finite", "error") in checks(report) and not report.ok


def test_duplicates_short_episodes_and_timestamps(tmp_path):
    first: dict[str, np.ndarray] = {}

    def duplicate(rid, i, a):
        if rid == "go1" and i == 0:
            first.update({k: v.copy() for k, v in a.items()})
        if rid == "go1" and i == 1:
            a.update({k: v.copy() for k, v in first.items()})

    assert ("duplicate_episode", "warning") in checks(doctor(write_pool(tmp_path / "d",
                                                                        duplicate)))
    short = doctor(write_pool(tmp_path / "s", episodes=2, length=6))
    assert ("short_episode", "warning") in checks(short)

    stamped = write_pool(tmp_path / "t")
    rewrite_shard(stamped, 0, lambda t: set_column(t, "timestamp",
                                                    t["timestamp"].to_numpy() * 1.5))
    assert ("timestamps", "error") in checks(doctor(stamped))


def test_cli_prints_the_table_and_fails_on_errors(tmp_path, capsys):
    clean = write_pool(tmp_path / "clean")
    assert main(["doctor", str(clean)]) == 0
    assert "no findings" in capsys.readouterr().out
    bad = write_pool(tmp_path / "bad", _on("go1", 0, _degrees))
    assert main(["doctor", str(bad), "--json"]) == 1
    out = json.loads(capsys.readouterr().out)
    assert out["ok"] is False and "joint_units" in {f["check"] for f in out["findings"]}
