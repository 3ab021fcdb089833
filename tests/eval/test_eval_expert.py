"""Evaluation of the built-in experts on short cells: records, summaries, determinism."""

from __future__ import annotations

import csv
import io
import json

import numpy as np
import pytest

from locodata.eval.evaluate import default_seconds, evaluate
from locodata.eval.results import EvalResults


@pytest.fixture(scope="module")
def expert_results():
    return evaluate("expert", robots="go1", terrains="flat,stairs:0.13", episodes=2,
                    expert="trot", seconds=2.0, batch=3)


def test_cells_and_episodes(expert_results):
    res = expert_results
    assert res.robots == ["go1"] and res.terrains == ["flat", "stairs:0.13"]
    assert len(res.cells) == 2 and len(res.episodes) == 4
    flat = res.cell("go1", "flat")
    assert flat.episodes == 2 and flat.command == [1.0, 0.0, 0.0]
    assert flat.seconds == 2.0 and flat.command_source == "--command-vx"
    # the trot walks go1 on flat ground for 2 s at about the command
    assert flat.successes == 2 and flat.passed
    assert flat.speed_error is not None and flat.speed_error < 0.25
    stairs = res.cell("go1", "stairs:0.13")
    # the trot (in its stairs mode) cannot climb 8 steps in 2 s; it is given the command it
    # follows there
    assert stairs.successes == 0 and not stairs.passed
    assert stairs.command == [0.5, 0.0, 0.0]
    assert stairs.steps_climbed is not None and stairs.progress is not None
    for e in res.episodes:
        assert e.steps <= 100 and e.termination in ("time_limit", "fall", "success")
        assert e.duration == pytest.approx(e.steps * 0.02)
    assert res.config["sim_steps"] == 4 * sum(e.steps for e in res.episodes)
    assert res.role("go1") == ""  # experts have no role


def test_traces(expert_results):
    tr = expert_results.traces[("go1", "flat")]
    n = expert_results.cell("go1", "flat")
    first = next(e for e in expert_results.episodes if e.terrain == "flat" and e.episode == 0)
    assert tr.base_pos.shape == (first.steps + 1, 3) and tr.foot_contact.shape[1] == 4
    assert set(np.unique(tr.foot_contact)) <= {0.0, 1.0}
    assert tr.foot_contact.mean() > 0.2  # a trot keeps feet on the ground much of the time
    assert tr.base_pos[-1, 0] > tr.base_pos[0, 0] + 0.5 * n.mean_vx
    assert not tr.attention


def test_deterministic_and_independent_of_batch_for_experts():
    a = evaluate("expert", robots="go1", terrains="flat", episodes=2, expert="trot",
                 seconds=1.2, seed=7, batch=1)
    b = evaluate("expert", robots="go1", terrains="flat", episodes=2, expert="trot",
                 seconds=1.2, seed=7, batch=2)
    c = evaluate("expert", robots="go1", terrains="flat", episodes=2, expert="trot",
                 seconds=1.2, seed=8)
    assert [e.seed for e in a.episodes] == [e.seed for e in b.episodes]
    assert [e.mean_velocity for e in a.episodes] == [e.mean_velocity for e in b.episodes]
    assert [e.seed for e in a.episodes] != [e.seed for e in c.episodes]


def test_formats_round_trip(expert_results, tmp_path):
    res = expert_results
    md = res.to_markdown()
    assert "| Robot | Mode | flat | stairs:0.13 |" in md
    assert "| go1 | — | ✓ 2/2" in md and "✗ 0/2" in md
    assert ("`stairs:0.13`: vx 0.5 m/s (--command-vx, clamped to the trot expert's range),"
            " limit 2 s") in md
    rows = list(csv.DictReader(io.StringIO(res.to_csv())))
    assert [r["terrain"] for r in rows] == ["flat", "stairs:0.13"]
    assert rows[0]["passed"] == "True" and float(rows[0]["success_rate"]) == 1.0
    assert rows[1]["speed_error"] == ""  # only flat cells report speed tracking
    files = res.save(tmp_path / "out")
    d = json.loads(files["json"].read_text())
    assert d["format"] == "locodata-eval" and len(d["cells"]) == 2 and len(d["episodes"]) == 4
    assert d["machine"]["cores"] >= 1
    again = EvalResults.load(tmp_path / "out")
    assert again.to_markdown() == md and again.to_csv() == res.to_csv()
    assert set(again.traces) == set(res.traces)
    np.testing.assert_array_equal(again.traces[("go1", "flat")].foot_contact,
                                  res.traces[("go1", "flat")].foot_contact)
    ep_rows = list(csv.DictReader(io.StringIO(files["episodes_csv"].read_text())))
    assert len(ep_rows) == 4 and json.loads(ep_rows[0]["command"]) == [1.0, 0.0, 0.0]


def test_default_time_limits_fit_the_command():
    from locodata import robots

    go1 = robots.get("go1")
    assert default_seconds("flat", go1, 1.0) == 10.0
    fast, slow = default_seconds("stairs:0.13", go1, 1.0), default_seconds("stairs:0.13", go1, 0.1)
    assert fast == 10.0 and 70.0 < slow <= 120.0
    assert default_seconds("slope:25", go1, 0.01) == 120.0


def test_workers_give_the_same_records():
    kwargs = dict(robots="go1,a1", terrains="flat", episodes=1, expert="trot", seconds=1.0)
    one = evaluate("expert", workers=1, **kwargs)
    two = evaluate("expert", workers=2, **kwargs)
    assert [(e.robot, e.seed, e.steps, e.mean_velocity) for e in one.episodes] == [
        (e.robot, e.seed, e.steps, e.mean_velocity) for e in two.episodes]


def test_a_robot_or_terrain_named_twice_is_evaluated_once():
    res = evaluate("expert", robots=["go1", "go1"], terrains=["flat", "flat"], episodes=1,
                   expert="trot", seconds=0.2, batch=1)
    assert res.robots == ["go1"] and res.terrains == ["flat"]
    assert len(res.episodes) == 1 and res.cell("go1", "flat").episodes == 1


def test_a_speed_range_is_refused_with_a_clear_error():
    from locodata.eval.config import EvalError

    with pytest.raises(EvalError, match="command_vx must be a number"):
        evaluate("expert", robots="go1", terrains="flat", command_vx="0.8:1.2", seconds=0.2)


def test_commands_note_keeps_each_speed_next_to_its_own_time_limit():
    """Experts that clamp differently give one terrain two commands (the crawl and the trot)."""
    from locodata.eval.results import CellResult

    cells = [CellResult(robot=robot, terrain="stairs:0.17", role="", label="", command=[vx, 0, 0],
                        command_source=f"--command-vx, clamped to the {name} expert's range",
                        seconds=limit)
             for robot, name, vx, limit in (("go1", "stairs", 0.05, 120.0),
                                            ("b2", "trot", 0.5, 19.6),
                                            ("aliengo", "trot", 0.5, 18.2))]
    note = EvalResults(config={}, cells=cells, episodes=[]).commands_note()
    assert ("`stairs:0.17`: vx 0.05 m/s (--command-vx, clamped to the stairs expert's range),"
            " limit 120 s and vx 0.5 m/s (--command-vx, clamped to the trot expert's range),"
            " limit 18.2, 19.6 s.") in note
