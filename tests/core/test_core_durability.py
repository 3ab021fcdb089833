"""Crashes and concurrency: SIGKILL mid-episode or at random moments, interrupted commits,
compactions and stats writes, and two writer processes appending to one directory."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import numpy as np
import pytest
from core_helpers import episode_arrays, errors, warnings_of

import locodata
from locodata.dataset import commit as dataset_files

# opening a dataset killed mid-commit warns that it recovered the episodes table: expected here
pytestmark = pytest.mark.filterwarnings(
    "ignore:.*sha256 does not match the manifest:RuntimeWarning")

HELPERS = str(Path(__file__).resolve().parent)
ROBOTS = ("go1", "b2")

CHILD_PRELUDE = f"""
import sys, time
sys.path.insert(0, {HELPERS!r})
from core_helpers import episode_arrays
import locodata
"""


def spawn(code: str, *args: str) -> subprocess.Popen:
    return subprocess.Popen([sys.executable, "-c", CHILD_PRELUDE + textwrap.dedent(code), *args],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)


def wait_ready(proc: subprocess.Popen, timeout: float = 60.0) -> None:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        line = proc.stdout.readline()
        if line.strip() == "READY":
            return
        if proc.poll() is not None:
            raise AssertionError(f"child exited early: {proc.stderr.read()}")
    raise AssertionError("child never became ready")


def kill(proc: subprocess.Popen) -> None:
    os.kill(proc.pid, signal.SIGKILL)
    proc.wait(timeout=30)
    proc.stdout.close()
    proc.stderr.close()


def write_episode(w, seed: int, length: int, robot: str = "go1") -> None:
    w.begin_episode(robot_id=robot, terrain="flat", seed=seed, expert=f"e{seed}")
    w.add_steps(**episode_arrays(seed, length))
    w.end_episode(success=True)


def assert_episodes_match_their_seeds(root: Path) -> list[int]:
    """Every stored episode's frames equal what its seed generates; returns the seeds."""
    ds = locodata.open(root)
    seeds = ds.episodes["seed"].to_pylist()
    for i, seed, length in zip(ds.episode_indices, seeds, ds.lengths, strict=True):
        got = ds.episode(int(i))
        want = episode_arrays(seed, int(length))
        for name, values in want.items():
            np.testing.assert_array_equal(got[name], values, err_msg=f"episode {i} {name}")
        assert got["frame_index"].tolist() == list(range(int(length)))
    return seeds


def test_sigkill_mid_episode_keeps_finished_episodes_and_append_continues(tmp_path):
    root = tmp_path / "ds"
    proc = spawn("""
        root = sys.argv[1]
        w = locodata.DatasetWriter(root, robots=["go1", "b2"], commit_every=1)
        for i in range(5):
            w.begin_episode(robot_id=["go1", "b2"][i % 2], terrain="flat", seed=i, expert=f"e{i}")
            w.add_steps(**episode_arrays(i, 10 + i))
            w.end_episode(success=True)
        w.begin_episode(robot_id="go1", terrain="flat", seed=999)
        w.add_steps(**episode_arrays(999, 7))
        print("READY", flush=True)
        time.sleep(120)
    """, str(root))
    wait_ready(proc)
    kill(proc)

    problems = locodata.validate(root)
    assert not errors(problems), problems
    assert [p.message.split(" (")[0] for p in warnings_of(problems)] == ["no stats recorded"]
    assert assert_episodes_match_their_seeds(root) == [0, 1, 2, 3, 4]
    assert locodata.open(root).robot_ids.tolist() == ["go1", "b2", "go1", "b2", "go1"]

    with locodata.DatasetWriter(root, mode="append") as w:
        write_episode(w, 5, 11, robot="b2")
        write_episode(w, 6, 12)
    assert locodata.validate(root) == []
    ds = locodata.open(root)
    assert ds.episode_indices.tolist() == list(range(7))
    assert assert_episodes_match_their_seeds(root) == list(range(7))


@pytest.mark.parametrize("delay", [0.0, 0.07, 0.25])
def test_sigkill_at_a_random_moment(tmp_path, delay):
    """Tiny episodes make commits dominate, so the kill usually lands inside one."""
    root = tmp_path / "ds"
    proc = spawn("""
        root = sys.argv[1]
        w = locodata.DatasetWriter(root, robots=["go1"], commit_every=1)
        i = 0
        while True:
            w.begin_episode(robot_id="go1", terrain="flat", seed=i, expert=f"e{i}")
            w.add_steps(**episode_arrays(i, 3 + i % 5))
            w.end_episode(success=True)
            if i == 0:
                print("READY", flush=True)
            i += 1
    """, str(root))
    wait_ready(proc)
    time.sleep(delay)
    kill(proc)

    assert not errors(locodata.validate(root))
    seeds = assert_episodes_match_their_seeds(root)
    assert seeds == list(range(len(seeds))) and seeds
    with locodata.DatasetWriter(root, mode="append") as w:
        write_episode(w, len(seeds), 4)
    assert locodata.validate(root) == []
    assert assert_episodes_match_their_seeds(root) == list(range(len(seeds) + 1))


class Crash(BaseException):
    """Stands in for the process dying at a chosen point (not caught by the writer)."""


def crash_on_call(monkeypatch, target, name: str, call: int) -> None:
    """Make ``target.name`` raise :class:`Crash` on its ``call``-th call (1-based)."""
    real = getattr(target, name)
    count = {"n": 0}

    def wrapper(*args, **kwargs):
        count["n"] += 1
        if count["n"] == call:
            raise Crash(name)
        return real(*args, **kwargs)

    monkeypatch.setattr(target, name, wrapper)


def test_crash_between_episodes_table_and_manifest(tmp_path, monkeypatch):
    root = tmp_path / "ds"
    w = locodata.DatasetWriter(root, robots=["go1"], commit_every=1)
    write_episode(w, 0, 6)
    # the next commit writes shard and episodes.parquet, then dies before the manifest
    crash_on_call(monkeypatch, dataset_files, "write_manifest", 1)
    with pytest.raises(Crash):
        write_episode(w, 1, 7)
    monkeypatch.undo()

    with pytest.warns(RuntimeWarning, match="sha256 does not match the manifest"):
        ds = locodata.open(root)
    assert ds.lengths.tolist() == [6]
    problems = locodata.validate(root)
    assert not errors(problems)
    assert {p.file for p in warnings_of(problems)} >= {"episodes.parquet"}
    assert any(p.file.startswith("data/shard-") and "not listed" in p.message
               for p in warnings_of(problems))

    with locodata.DatasetWriter(root, mode="append") as w2:  # repairs, then continues
        write_episode(w2, 1, 7)
    assert locodata.validate(root) == []
    assert assert_episodes_match_their_seeds(root) == [0, 1]


def test_crash_during_compaction(tmp_path, monkeypatch):
    root = tmp_path / "ds"
    w = locodata.DatasetWriter(root, robots=["go1"], commit_every=1)
    for i in range(4):
        write_episode(w, i, 5 + i)
    # close() compacts: merged shard, episodes.parquet (new offsets), then the manifest: die there
    crash_on_call(monkeypatch, dataset_files, "write_manifest", 1)
    with pytest.raises(Crash):
        w.close()
    monkeypatch.undo()
    with pytest.warns(RuntimeWarning):
        assert locodata.open(root).num_episodes == 4
    assert not errors(locodata.validate(root))
    assert assert_episodes_match_their_seeds(root) == [0, 1, 2, 3]
    with locodata.DatasetWriter(root, mode="append"):
        pass
    assert locodata.validate(root) == []
    assert len(locodata.open(root).manifest.shards) == 1


def test_crash_while_writing_stats(tmp_path, monkeypatch):
    root = tmp_path / "ds"
    with locodata.DatasetWriter(root, robots=["go1"]) as w:
        write_episode(w, 0, 5)
    w = locodata.DatasetWriter(root, mode="append")
    write_episode(w, 1, 6)
    # finalize: manifest without stats, stats.json, manifest with stats: die before the last
    crash_on_call(monkeypatch, dataset_files, "write_manifest", 2)
    with pytest.raises(Crash):
        w.close()
    monkeypatch.undo()
    problems = locodata.validate(root)
    assert not errors(problems)
    assert [p.file for p in problems] == ["stats.json"]  # "no stats recorded": a warning


def test_two_writer_processes_append_concurrently(tmp_path):
    root = tmp_path / "shared"
    code = """
        root, worker = sys.argv[1], int(sys.argv[2])
        print("READY", flush=True)
        sys.stdin.readline()  # start together
        with locodata.DatasetWriter(root, robots=["go1", "b2"], mode="append",
                                    commit_every=1) as w:
            for i in range(6):
                seed = 100 * worker + i
                w.begin_episode(robot_id=["go1", "b2"][worker], terrain="flat", seed=seed)
                w.add_steps(**episode_arrays(seed, 5 + i))
                w.end_episode(success=True)
    """
    procs = [subprocess.Popen([sys.executable, "-c", CHILD_PRELUDE + textwrap.dedent(code),
                               str(root), str(k)], stdin=subprocess.PIPE, stdout=subprocess.PIPE,
                              stderr=subprocess.PIPE, text=True) for k in (0, 1)]
    for p in procs:
        wait_ready(p)
    for p in procs:
        p.stdin.write("go\n")
        p.stdin.flush()
    for p in procs:
        _, err = p.communicate(timeout=120)
        assert p.returncode == 0, err

    assert locodata.validate(root) == []
    seeds = assert_episodes_match_their_seeds(root)
    assert sorted(seeds) == [0, 1, 2, 3, 4, 5, 100, 101, 102, 103, 104, 105]
    ds = locodata.open(root)
    assert ds.episode_indices.tolist() == list(range(12))
    assert ds.stats["frames"] == ds.num_frames
