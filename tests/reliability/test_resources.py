"""Resource bounds: a dataset generated on the fly streams through the loader in bounded memory.

Streaming a dataset four times larger must not need more memory: the peak RSS of the streaming
process (each phase in its own process) grows by far less than the data. benchmarks/soak.py
runs the same code on 10 GB.
"""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

HERE = Path(__file__).resolve().parent


def phase(*args: str) -> dict:
    done = subprocess.run([sys.executable, str(HERE / "rel_bigdata.py"), *args],
                          capture_output=True, text=True, timeout=600)
    assert done.returncode == 0, done.stderr[-3000:]
    return json.loads(done.stdout.strip().splitlines()[-1])


def test_streaming_memory_does_not_grow_with_the_dataset(tmp_path):
    root = tmp_path / "big"
    small = phase("write", str(root), "--gb", "0.02", "--commit-every", "20")
    s1 = phase("stream", str(root), "--group-mb", "4")
    large = phase("write", str(root), "--gb", "0.08", "--commit-every", "20")  # appends
    s2 = phase("stream", str(root), "--group-mb", "4")
    assert s1["frames"] == small["frames"] and s2["frames"] == large["frames"]
    grown_data_mb = (large["logical_bytes"] - small["logical_bytes"]) / 1e6
    grown_rss_mb = s2["peak_rss_mb"] - s1["peak_rss_mb"]
    print(f"data {small['logical_bytes'] / 1e6:.0f} -> {large['logical_bytes'] / 1e6:.0f} MB,"
          f" streaming peak RSS {s1['peak_rss_mb']} -> {s2['peak_rss_mb']} MB")
    assert grown_rss_mb < 0.25 * grown_data_mb, (s1, s2)
    # and the writer, too, holds one commit at a time, not the dataset
    assert large["peak_rss_mb"] - small["peak_rss_mb"] < 0.25 * grown_data_mb, (small, large)


def test_compaction_bounds_shards_by_their_size_in_memory(tmp_path):
    """Well-compressed frames (here: zeros) must not merge into shards far larger in memory
    than ``shard_size_mb``: readers load a whole shard to read one episode."""
    import numpy as np

    import locodata
    from locodata.dataset.commit import frame_row_bytes
    from locodata.format.features import REQUIRED_FEATURES

    root = tmp_path / "zeros"
    with locodata.DatasetWriter(root, robots=["go1"], shard_size_mb=0.5, commit_every=1) as w:
        for k in range(80):
            w.begin_episode(robot_id="go1", terrain="flat", seed=k)
            w.add_steps(**{f: np.zeros((500, s.width), np.float32)
                           for f, s in REQUIRED_FEATURES.items()})
            w.end_episode(success=True)
    m = locodata.open(root).manifest
    row_bytes = frame_row_bytes(m.features)
    assert sum(s.bytes for s in m.shards) < 0.1 * sum(s.rows for s in m.shards) * row_bytes
    assert len(m.shards) > 1
    assert max(s.rows for s in m.shards) * row_bytes <= 0.5e6
    assert not [p for p in locodata.validate(root) if p.severity == "error"]
