"""Large synthetic datasets generated on the fly, and streaming them in bounded memory.

Run as a script so each phase's peak RSS is its own process's::

    python rel_bigdata.py write  OUT --gb 10      # -> {"frames", "logical_bytes", ...}
    python rel_bigdata.py stream OUT --group-mb 256

``write`` never holds more than one commit's episodes (``commit_every``) in memory; ``stream``
opens the dataset and walks every frame through the loader in groups of whole episodes (at
most ``--group-mb`` of frame data each: one ``Loader`` per ``select``), so memory depends on the
group size, not on the dataset's. Both print one JSON line with ``peak_rss_mb``.
"""

from __future__ import annotations

import argparse
import json
import resource
import sys
import time
from pathlib import Path

import numpy as np

EPISODE_FRAMES = 1000
ROBOTS = ("go1", "aliengo", "b2")


def frame_bytes(features) -> int:
    """Bytes of one frame as stored uncompressed: features plus the index/flag columns."""
    from locodata.format.features import FRAME_COLUMNS

    return sum(s.width * np.dtype(s.dtype).itemsize for s in {**FRAME_COLUMNS,
                                                              **features}.values())


def episode(k: int, robot_default: np.ndarray) -> dict[str, np.ndarray]:
    """A smooth gait-like episode (compresses like real data, not like zeros or noise)."""
    t = np.arange(EPISODE_FRAMES, dtype=np.float32)[:, None] / 50.0
    phase = np.float32(k % 97) / 97 * 2 * np.pi
    legs = np.arange(12, dtype=np.float32)[None, :]
    wave = np.sin(2 * np.pi * 1.7 * t + phase + legs)
    rng = np.random.default_rng(k)
    jitter = np.round(rng.normal(0, 0.01, (EPISODE_FRAMES, 12)), 3).astype(np.float32)
    action = (0.4 * wave + jitter).astype(np.float32)
    pos = (robot_default[None, :] + 0.25 * action).astype(np.float32)
    vel = np.gradient(pos, 1 / 50.0, axis=0).astype(np.float32)
    three = np.stack([np.sin(t[:, 0] + phase), np.cos(t[:, 0]), -np.ones(EPISODE_FRAMES)], 1)
    return {"joint_pos": pos, "joint_vel": vel, "projected_gravity": three.astype(np.float32),
            "base_ang_vel": (0.1 * three).astype(np.float32),
            "command": np.tile(np.float32([0.5 + 0.01 * (k % 50), 0, 0]), (EPISODE_FRAMES, 1)),
            "action": action}


def peak_rss_mb() -> float:
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0


def write(out: Path, gb: float, *, commit_every: int = 200, start: int = 0) -> dict:
    """Write episodes until the dataset holds ``gb`` GB of frame data (resumable: appends)."""
    import locodata
    from locodata import robots as registry
    from locodata.format.features import REQUIRED_FEATURES

    specs = [registry.get(r) for r in ROBOTS]
    per_episode = frame_bytes(REQUIRED_FEATURES) * EPISODE_FRAMES
    total = int(gb * 1e9 // per_episode)
    started = time.perf_counter()
    mode = "append" if (out / "locodata.json").exists() else "create"
    done = locodata.open(out).num_episodes if mode == "append" else 0
    with locodata.DatasetWriter(out, robots=specs, mode=mode, commit_every=commit_every,
                                shard_size_mb=1e6, compact_on_close=False) as w:
        defaults = {s.id: np.asarray(s.default_joint_pos, np.float32) for s in specs}
        for k in range(done, total):
            robot = ROBOTS[k % len(ROBOTS)]
            w.begin_episode(robot_id=robot, terrain="flat", seed=k, expert="bigdata")
            w.add_steps(**episode(k, defaults[robot]))
            w.end_episode(success=True)
    disk = sum(p.stat().st_size for p in out.rglob("*") if p.is_file())
    return {"episodes": total, "frames": total * EPISODE_FRAMES,
            "logical_bytes": total * per_episode, "disk_bytes": disk,
            "written_now": total - done, "seconds": round(time.perf_counter() - started, 1),
            "peak_rss_mb": round(peak_rss_mb(), 1)}


def stream(root: Path, group_mb: float, *, batch_size: int = 64, window: int = 100) -> dict:
    """Every frame through the loader, a group of episodes at a time; checks what it reads."""
    import locodata
    from locodata.dataset.loader import Loader

    started = time.perf_counter()
    ds = locodata.open(root)
    open_rss = peak_rss_mb()
    per_frame = frame_bytes(ds.features)
    lengths = ds.lengths
    budget = max(1, int(group_mb * 1e6 // per_frame))
    shards = ds.episodes["shard"].to_numpy()
    order = np.lexsort((ds.episodes["row_offset"].to_numpy(), shards))  # storage order
    frames = batches = 0
    check = 0.0
    group: list[int] = []
    size = 0

    def flush(rows: list[int]) -> None:
        nonlocal frames, batches, check
        sel = ds.select(episodes=ds.episode_indices[rows])
        loader = Loader(sel, batch_size=batch_size, mode="chunks", window=window, seed=0)
        for batch in loader:
            frames += int(batch.mask.sum())
            batches += 1
            check += float(batch.action[batch.mask][:, 0].sum())
        del loader
        sel.release()

    for row in order.tolist():
        group.append(row)
        size += int(lengths[row])
        if size >= budget:
            flush(group)
            group, size = [], 0
    if group:
        flush(group)
    assert frames == ds.num_frames, (frames, ds.num_frames)
    return {"frames": frames, "batches": batches, "group_mb": group_mb,
            "seconds": round(time.perf_counter() - started, 1),
            "open_peak_rss_mb": round(open_rss, 1), "peak_rss_mb": round(peak_rss_mb(), 1),
            "action_checksum": round(check, 3)}


def main(argv: list[str] | None = None) -> None:
    p = argparse.ArgumentParser(description=__doc__)
    p.add_argument("phase", choices=["write", "stream"])
    p.add_argument("path", type=Path)
    p.add_argument("--gb", type=float, default=10.0)
    p.add_argument("--group-mb", type=float, default=256.0)
    p.add_argument("--commit-every", type=int, default=200)
    a = p.parse_args(argv)
    if a.phase == "write":
        out = write(a.path, a.gb, commit_every=a.commit_every)
    else:
        out = stream(a.path, a.group_mb)
    print(json.dumps(out), flush=True)


if __name__ == "__main__":
    main(sys.argv[1:])
