"""Concurrency: two writer processes appending to one dataset while a reader opens it, and two
collectors on one output folder.

The reader must only ever see committed episodes (every episode it reads holds exactly the
frames its writer wrote) and the final dataset must hold every episode exactly once.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import warnings
from pathlib import Path

import numpy as np
import pytest

import locodata
from locodata.errors import FormatError

EPISODES_PER_WRITER = 12
WRITER = """
import sys, numpy as np, locodata
from locodata.format.features import REQUIRED_FEATURES
root, wid, n = sys.argv[1], int(sys.argv[2]), int(sys.argv[3])
with locodata.DatasetWriter(root, robots=["go1"], mode="append", shard_size_mb=0.05) as w:
    for k in range(n):
        tag = wid * 1000 + k
        length = 5 + (tag * 7) % 23
        rng = np.random.default_rng(tag)
        w.begin_episode(robot_id="go1", terrain="flat", seed=tag, expert=f"writer{wid}")
        w.add_steps(**{f: rng.normal(size=(length, s.width)).astype(np.float32)
                       for f, s in REQUIRED_FEATURES.items()})
        w.end_episode(success=True)
"""


def expected_frames(tag: int) -> dict[str, np.ndarray]:
    from locodata.format.features import REQUIRED_FEATURES

    length = 5 + (tag * 7) % 23
    rng = np.random.default_rng(tag)
    return {f: rng.normal(size=(length, s.width)).astype(np.float32)
            for f, s in REQUIRED_FEATURES.items()}


def read_snapshot(root: Path) -> set[int]:
    """Open the dataset once and check every episode against what its writer wrote."""
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)  # a commit in flight: recovered, warned
        ds = locodata.open(root)
    assert ds.num_episodes == ds.manifest.counts.episodes
    tags = []
    for rec, arrays in ds.iter_episodes():
        want = expected_frames(rec["seed"])
        for name, values in want.items():
            np.testing.assert_array_equal(arrays[name], values, err_msg=f"episode {rec}")
        assert arrays["frame_index"].tolist() == list(range(len(values)))
        tags.append(rec["seed"])
    assert len(tags) == len(set(tags)), "an episode appears twice"
    return set(tags)


def test_two_writers_and_a_reader(tmp_path):
    root = tmp_path / "shared"
    locodata.DatasetWriter(root, robots=["go1"]).close()
    procs = [subprocess.Popen([sys.executable, "-c", WRITER, str(root), str(w),
                               str(EPISODES_PER_WRITER)], stderr=subprocess.PIPE)
             for w in (1, 2)]
    seen: set[int] = set()
    snapshots = races = 0
    while any(p.poll() is None for p in procs) or snapshots == 0:
        try:
            tags = read_snapshot(root)
        except FormatError as exc:  # a writer's close() merged shards under an open reader
            assert "compacted the dataset after it was opened" in str(exc), exc
            races += 1
            continue
        assert seen <= tags, "committed episodes disappeared"
        seen = tags
        snapshots += 1
    for p in procs:
        assert p.wait(60) == 0, p.stderr.read().decode()
        p.stderr.close()
    final = read_snapshot(root)
    want = {w * 1000 + k for w in (1, 2) for k in range(EPISODES_PER_WRITER)}
    assert final == want
    assert not [p for p in locodata.validate(root) if p.severity == "error"]
    assert snapshots >= 2
    print(f"reader snapshots: {snapshots}, reopened after compaction: {races}")


COLLECT_PAUSED = """
import sys, time
from pathlib import Path
from locodata.collect.collection import collect
out, gate = sys.argv[1], Path(sys.argv[2])
def hold(summary, result):
    if summary.episodes == 1:
        print("PAUSED", flush=True)
        while not gate.exists():
            time.sleep(0.05)
collect(out, "go1", "flat", episodes=3, seconds=0.4, seed=3, progress=hold)
"""


def test_a_second_collector_is_refused_and_nothing_is_duplicated(tmp_path):
    from locodata.cli import main

    out, gate = tmp_path / "pool", tmp_path / "go-on"
    first = subprocess.Popen([sys.executable, "-c", COLLECT_PAUSED, str(out), str(gate)],
                             stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        assert first.stdout.readline().strip() == "PAUSED", first.stderr.read()
        snapshot = locodata.open(out)  # a reader while the first collector is mid-run
        assert snapshot.num_episodes == 1
        assert not [p for p in locodata.validate(out) if p.severity == "error"]
        for extra in ([], ["--resume"]):
            code = main(["collect", "--robots", "go1", "--terrains", "flat", "--episodes", "3",
                         "--seconds", "0.4", "--seed", "3", "--out", str(out), *extra])
            assert code == 1
    finally:
        gate.touch()
        assert first.wait(120) == 0, first.stderr.read()
        first.stdout.close()
        first.stderr.close()
    ds = locodata.open(out)
    tasks = sorted(json.loads(e)["task"] for e in ds.episodes["extra"].to_pylist())
    assert tasks == [0, 1, 2]
    assert not [p for p in locodata.validate(out) if p.severity == "error"]


def test_collect_refusal_message_is_one_line(tmp_path, capsys):
    from locodata.cli import main
    from locodata.collect.collection import RUN_LOCK_NAME

    out = tmp_path / "busy"
    out.mkdir()
    import fcntl

    fd = os.open(out / RUN_LOCK_NAME, os.O_RDWR | os.O_CREAT)
    fcntl.flock(fd, fcntl.LOCK_EX)
    try:
        code = main(["collect", "--robots", "go1", "--terrains", "flat", "--episodes", "1",
                     "--seconds", "0.2", "--out", str(out)])
    finally:
        os.close(fd)
    err = capsys.readouterr().err.strip().splitlines()
    assert code == 1 and len(err) == 1 and "another locodata collect" in err[0], err
    assert not (out / "locodata.json").exists()


def test_reader_opened_before_a_compaction_gets_a_clear_error(tmp_path):
    """A writer's close() merges small shards and deletes them; a reader that opened the old
    manifest is told to reopen (not that the dataset is damaged), and reopening works."""
    from locodata.dataset.synthetic import make_synthetic_dataset

    root = tmp_path / "ds"
    make_synthetic_dataset(root, robots=("go1",), terrains=("flat",), episodes_per_group=6,
                           length=(10, 20), commit_every=1, shard_size_mb=0.001)
    stale = locodata.open(root)
    assert len(stale.manifest.shards) > 1
    locodata.DatasetWriter(root, mode="append", shard_size_mb=100).close()  # compacts
    with pytest.raises(FormatError, match="compacted the dataset after it was opened"):
        stale.episode(int(stale.episode_indices[0]))
    fresh = locodata.open(root)
    assert len(fresh.manifest.shards) == 1 and fresh.num_episodes == 6
    fresh.episode(int(fresh.episode_indices[0]))
