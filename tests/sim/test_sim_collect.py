"""`locodata collect`: valid datasets, determinism across workers, resume, bad input."""

from __future__ import annotations

import json

import numpy as np
import pytest

import locodata
from locodata.cli import main
from locodata.collect.collection import collect
from locodata.collect.config import episode_seed
from locodata.format.features import PRIVILEGED_FEATURE_NAMES

ARGS = dict(robots="go1,b2", terrains="flat", episodes=2, seconds=1.0, pushes=True)


def arrays(path):
    ds = locodata.open(path)
    return ds, [ds.episode(i) for i in range(ds.num_episodes)]


def assert_same(a, b):
    assert len(a) == len(b)
    for ea, eb in zip(a, b, strict=True):
        assert ea.keys() == eb.keys()
        for k in ea:
            assert np.array_equal(ea[k], eb[k]), k


@pytest.fixture(scope="module")
def reference(tmp_path_factory):
    out = tmp_path_factory.mktemp("collect") / "ref"
    summary = collect(out, **ARGS, workers=1, seed=3)
    return out, summary


def test_collect_writes_a_valid_dataset_with_privileged_columns(reference):
    out, summary = reference
    assert summary.episodes == 4 and summary.written == 4
    assert locodata.validate(out, deep=True) == []
    ds, eps = arrays(out)
    assert set(PRIVILEGED_FEATURE_NAMES) | {"action_applied"} <= set(ds.features)
    rows = ds.episodes.to_pylist()
    assert [r["robot_id"] for r in rows] == ["go1", "go1", "b2", "b2"]
    assert [json.loads(r["extra"])["task"] for r in rows] == [0, 1, 2, 3]
    assert rows[0]["seed"] == episode_seed(3, "go1", "flat", 0)
    pert = json.loads(rows[0]["perturbation"])
    assert pert["action_noise_std"] == 0.2 and "pushes" in pert
    assert all(r["expert"] == "trot" and r["length"] == 50 for r in rows)
    noise = eps[0]["action_applied"] - eps[0]["action"]
    assert 0.15 < noise.std() < 0.25
    assert ds.manifest.extra["collect"]["noise"] is None  # the trot's default: 0.2
    assert ds.manifest.extra["collect"]["noise_by_terrain"] == {"flat": 0.2}


def test_same_seed_same_arrays_for_any_worker_count(reference, tmp_path):
    out, _ = reference
    collect(tmp_path / "two", **ARGS, workers=2, seed=3)
    assert_same(arrays(out)[1], arrays(tmp_path / "two")[1])
    collect(tmp_path / "other", **ARGS, workers=1, seed=4)
    assert not np.array_equal(arrays(out)[1][0]["joint_pos"],
                              arrays(tmp_path / "other")[1][0]["joint_pos"])


def test_resume_completes_an_interrupted_run(reference, tmp_path):
    out, _ = reference
    partial = tmp_path / "partial"

    def stop_after_two(summary, result):
        if summary.episodes == 2:
            raise KeyboardInterrupt

    with pytest.raises(KeyboardInterrupt):
        collect(partial, **ARGS, seed=3, progress=stop_after_two)
    assert locodata.open(partial).num_episodes == 2
    with pytest.raises(locodata.LocoDataError, match="holds a dataset already"):
        collect(partial, **ARGS, seed=3)
    with pytest.raises(locodata.LocoDataError, match="different parameters"):
        collect(partial, **{**ARGS, "episodes": 3}, seed=3, resume=True)
    summary = collect(partial, **ARGS, seed=3, resume=True, workers=2)
    assert summary.skipped == 2 and summary.episodes == 2
    assert locodata.validate(partial, deep=True) == []
    assert_same(arrays(out)[1], arrays(partial)[1])


def test_failed_episodes_are_kept_unless_successful_only(tmp_path):
    args = dict(robots="go1", terrains="slope:40", episodes=1, seconds=1.0, expert="trot")
    summary = collect(tmp_path / "keep", **args)
    ds = locodata.open(tmp_path / "keep")
    assert ds.num_episodes == 1 and ds.episodes["success"].to_pylist() == [False]
    assert summary.successes == 0
    summary = collect(tmp_path / "drop", **args, successful_only=True)
    assert summary.episodes == 1 and summary.written == 0
    assert locodata.open(tmp_path / "drop").num_episodes == 0


@pytest.mark.parametrize("bad, message", [
    (["--robots", "nope", "--terrains", "flat"], "unknown robot 'nope'"),
    (["--robots", "go1", "--terrains", "stair:0.1"], "bad terrain 'stair:0.1'"),
    (["--robots", "go1", "--terrains", "stairs:0.45"], "impossible for robot 'go1'"),
    (["--robots", "go1", "--terrains", "flat", "--expert", "onnx:/no/such.onnx"],
     "policy file not found"),
    (["--robots", "go1", "--terrains", "flat", "--episodes", "0"], "episodes must be"),
])
def test_bad_input_exits_non_zero_and_writes_nothing(tmp_path, capsys, bad, message):
    out = tmp_path / "out"
    rc = main(["collect", *bad, "--seconds", "1", "--out", str(out)])
    assert rc == 1
    err = capsys.readouterr().err
    assert message in err and "Traceback" not in err and len(err.strip().splitlines()) == 1
    assert not out.exists()


def test_cli_collect_prints_a_summary(tmp_path, capsys):
    rc = main(["collect", "--robots", "go1", "--terrains", "flat", "--episodes", "1",
               "--seconds", "0.5", "--out", str(tmp_path / "cli"), "--noise", "0",
               "--command-vx", "0.4:0.6", "--json"])
    assert rc == 0
    summary = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert summary["episodes"] == 1 and summary["written"] == 1
    ep = locodata.open(tmp_path / "cli").episode(0)
    assert np.array_equal(ep["action"], ep["action_applied"])
    assert 0.4 <= ep["command"][0, 0] <= 0.6


def _kill_after_first_episode(argv: list[str], target, poll_s: float = 0.05) -> bool:
    """Run ``locodata <argv>`` in a subprocess and SIGKILL it once one episode is committed.

    Returns whether it was still running (and so was killed)."""
    import os
    import signal
    import subprocess
    import sys
    import time

    code = f"import sys; from locodata.cli import main; sys.exit(main({argv!r}))"
    proc = subprocess.Popen([sys.executable, "-c", code], stdout=subprocess.DEVNULL,
                            stderr=subprocess.DEVNULL)
    deadline = time.time() + 120
    while time.time() < deadline and proc.poll() is None:
        manifest = target / "locodata.json"
        if manifest.exists() and json.loads(manifest.read_text())["counts"]["episodes"] >= 1:
            break
        time.sleep(poll_s)
    killed = proc.poll() is None
    if killed:
        os.kill(proc.pid, signal.SIGKILL)
    proc.wait()
    return killed


def test_kill_loses_at_most_in_flight_episodes_and_resume_completes(reference, tmp_path):
    out, _ = reference
    target = tmp_path / "killed"
    argv = ["collect", "--robots", "go1,b2", "--terrains", "flat", "--episodes", "2",
            "--seconds", "1", "--pushes", "--seed", "3", "--out", str(target), "--workers", "2"]
    _kill_after_first_episode(argv, target)
    partial = locodata.open(target)
    assert 1 <= partial.num_episodes <= 4
    assert main(argv + ["--resume"]) == 0
    assert locodata.validate(target, deep=True) == []
    assert_same(arrays(out)[1], arrays(target)[1])


def test_mjcf_without_the_expected_joints_writes_nothing(tmp_path, user_mjcf):
    from locodata import robots
    from locodata.format.models import ModelSource

    path = user_mjcf({"RR_knee": "rear_right_knee"}, keep_floor=True)
    robot = robots.get("go1").model_copy(update={
        "id": "mjcf-go1", "model": ModelSource(kind="mjcf", path=str(path))})
    out = tmp_path / "out"
    with pytest.raises(locodata.LocoDataError, match=r"lacks joint\(s\) \['RR_knee'\]"):
        collect(out, [robot], "flat", episodes=1, seconds=0.5)
    assert not out.exists()


def test_killed_collector_releases_the_run_lock_at_once(tmp_path):
    """Forked workers must not keep the run lock alive after their parent is killed, or an
    immediate ``--resume`` is refused as if another collector were running."""
    import fcntl
    import os

    from locodata.collect.collection import RUN_LOCK_NAME

    target = tmp_path / "killed"
    argv = ["collect", "--robots", "go1", "--terrains", "flat", "--episodes", "6",
            "--seconds", "2", "--seed", "5", "--out", str(target), "--workers", "2"]
    assert _kill_after_first_episode(argv, target, poll_s=0.02), "finished before the kill"
    fd = os.open(target / RUN_LOCK_NAME, os.O_RDWR)
    try:
        fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)  # raises if a worker still holds it
    finally:
        os.close(fd)
    assert main(argv + ["--resume"]) == 0
    assert locodata.validate(target) == []
