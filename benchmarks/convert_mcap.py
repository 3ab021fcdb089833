"""MCAP conversion throughput on a synthetic dataset (default 100k frames): MB/s and frames/s.

Run:
    python benchmarks/convert_mcap.py                    # 100 episodes x 1000 frames
    python benchmarks/convert_mcap.py --frames 20000 --privileged

Measured in the same run, each the best of ``--repeats``:

- ``to_mcap`` (json and ros2 profiles) and ``from_mcap`` of that export (lossless path);
- baseline ``native-copy``: locodata → locodata (open, read every episode, write it again with
  ``DatasetWriter``), the work both directions share minus MCAP;
- floor ``mcap-write``/``mcap-read``: the mcap library alone moving the same messages
  (precomputed payloads written with the same chunking/zstd; messages iterated with CRC checks,
  not decoded).

MB/s is the size of the MCAP files divided by the wall time; frames/s is frames / wall time.
Every conversion is reported as a ratio to native-copy and to the mcap floor of its direction,
computed from CPU time (``time.process_time``), which a busy shared machine disturbs less than
wall time. The last line printed is one JSON object with every number.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import shutil
import sys
import tempfile
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any, NamedTuple


class Timing(NamedTuple):
    wall: float
    cpu: float


def timed(fn: Callable[[], Any], repeats: int, reset: Callable[[], None] | None = None) -> Timing:
    """Best wall and CPU time of ``repeats`` calls of ``fn`` (``reset`` runs untimed first)."""
    wall = cpu = float("inf")
    for _ in range(repeats):
        if reset is not None:
            reset()
        w0, c0 = time.perf_counter(), time.process_time()
        fn()
        wall = min(wall, time.perf_counter() - w0)
        cpu = min(cpu, time.process_time() - c0)
    return Timing(wall, cpu)


def make_source(root: Path, frames: int, privileged: bool) -> Any:
    from locodata.dataset.synthetic import make_synthetic_dataset

    robots = ["go1", "aliengo", "stoch3", "b2"]
    terrains = ["flat", "stairs:0.13", "stairs:0.17", "slope:25", "rough-slope:40"]
    length = 1000
    per_group = max(1, round(frames / (length * len(robots) * len(terrains))))
    return make_synthetic_dataset(root, robots=robots, terrains=terrains,
                                  episodes_per_group=per_group, length=length,
                                  privileged=privileged, seed=0)


def files_mb(files: list[Path]) -> float:
    return sum(f.stat().st_size for f in files) / 1e6


def native_copy(uri: str, out: Path) -> None:
    import locodata
    from locodata.dataset.writer import DatasetWriter

    ds = locodata.open(uri)
    with DatasetWriter(out, fps=ds.fps, robots=list(ds.robots.values()), features=ds.features,
                       mode="overwrite", commit_every=64) as w:
        for rec, arrays in ds.iter_episodes(list(ds.features)):
            w.begin_episode(robot_id=rec["robot_id"], terrain=rec["terrain"],
                            command=rec["command"], seed=rec["seed"])
            w.add_steps(**arrays)
            w.end_episode(success=rec["success"], termination=rec["termination"])


def load_messages(files: list[Path]) -> list[tuple[list[Any], list[Any], list[Any]]]:
    """Every file's schemas, channels and messages, in memory (untimed)."""
    from mcap.reader import make_reader

    out = []
    for path in files:
        with open(path, "rb") as f:
            reader = make_reader(f)
            summary = reader.get_summary()
            msgs = [(m.channel_id, m.log_time, m.data, m.sequence)
                    for _, _, m in reader.iter_messages(log_time_order=False)]
        out.append((list(summary.schemas.values()), list(summary.channels.values()), msgs))
    return out


def mcap_write_floor(loaded: list, out: Path) -> None:
    from mcap.writer import CompressionType, Writer

    from locodata.converters.mcap.exporter import CHUNK_SIZE

    out.mkdir(parents=True, exist_ok=True)
    for i, (schemas, channels, msgs) in enumerate(loaded):
        with open(out / f"{i:06d}.mcap", "wb") as f:
            w = Writer(f, chunk_size=CHUNK_SIZE, compression=CompressionType.ZSTD)
            w.start(profile="", library="bench")
            sid = {s.id: w.register_schema(s.name, s.encoding, s.data) for s in schemas}
            cid = {c.id: w.register_channel(c.topic, c.message_encoding, sid[c.schema_id])
                   for c in channels}
            add = w.add_message
            for ch, t, data, seq in msgs:
                add(cid[ch], log_time=t, data=data, publish_time=t, sequence=seq)
            w.finish()


def mcap_read_floor(files: list[Path]) -> int:
    from mcap.reader import make_reader

    n = 0
    for path in files:
        with open(path, "rb") as f:
            for _ in make_reader(f, validate_crcs=True).iter_messages(log_time_order=False):
                n += 1
    return n


def _row(t: Timing, frames: int) -> dict[str, Any]:
    return {"seconds": round(t.wall, 3), "cpu_seconds": round(t.cpu, 3),
            "frames_per_s": round(frames / t.wall), "frames_per_cpu_s": round(frames / t.cpu)}


def main(argv: list[str] | None = None) -> dict[str, Any]:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--frames", type=int, default=100_000)
    parser.add_argument("--repeats", type=int, default=2)
    parser.add_argument("--privileged", action="store_true",
                        help="add base pose, base velocity, foot contact, applied action")
    args = parser.parse_args(argv)

    from locodata.converters.mcap import from_mcap, to_mcap

    work = Path(tempfile.mkdtemp(prefix="locodata-bench-mcap-"))
    try:
        t0 = time.perf_counter()
        ds = make_source(work / "src", args.frames, args.privileged)
        frames = ds.num_frames
        print(f"source: {ds.num_episodes} episodes, {frames} frames, {len(ds.features)} "
              f"features, made in {time.perf_counter() - t0:.1f}s")
        rm = shutil.rmtree
        native_out = work / "native"
        t_native = timed(lambda: native_copy(ds.uri, native_out), args.repeats,
                         lambda: rm(native_out, ignore_errors=True))
        rows: dict[str, dict[str, Any]] = {}
        sizes: dict[str, float] = {}
        for profile in ("json", "ros2"):
            out, back = work / f"mcap-{profile}", work / f"back-{profile}"
            t_exp = timed(lambda o=out, p=profile: to_mcap(ds.uri, o, profile=p), args.repeats,
                          lambda o=out: rm(o, ignore_errors=True))
            files = sorted(out.glob("*.mcap"))
            sizes[profile] = files_mb(files)
            t_imp = timed(lambda o=out, b=back: from_mcap(o, b), args.repeats,
                          lambda b=back: rm(b, ignore_errors=True))
            loaded = load_messages(files)
            messages = sum(len(m[2]) for m in loaded)
            floor_out = work / f"floor-{profile}"
            t_fw = timed(lambda lo=loaded, o=floor_out: mcap_write_floor(lo, o), args.repeats,
                         lambda o=floor_out: rm(o, ignore_errors=True))
            t_fr = timed(lambda f=files: mcap_read_floor(f), args.repeats)
            del loaded
            for name, t, floor in ((f"{profile}-export", t_exp, t_fw),
                                   (f"{profile}-import", t_imp, t_fr)):
                rows[name] = {
                    **_row(t, frames),
                    "mcap_mb_per_s": round(sizes[profile] / t.wall, 2),
                    "mcap_mb_per_cpu_s": round(sizes[profile] / t.cpu, 2),
                    "x_native_cpu": round(t.cpu / t_native.cpu, 2),
                    "x_mcap_floor_cpu": round(t.cpu / floor.cpu, 2),
                }
            rows[f"{profile}-export"]["messages"] = messages
            rows[f"{profile}-mcap-write-floor"] = _row(t_fw, frames)
            rows[f"{profile}-mcap-read-floor"] = _row(t_fr, frames)
        rows["native-copy"] = _row(t_native, frames)
        print(f"{'step':<24}{'wall s':>8}{'cpu s':>8}{'MB/s':>7}{'frames/s':>10}"
              f"{'frames/cpu-s':>14}{'x native':>10}{'x floor':>9}")
        for name, r in rows.items():
            print(f"{name:<24}{r['seconds']:>8.2f}{r['cpu_seconds']:>8.2f}"
                  f"{r.get('mcap_mb_per_s', float('nan')):>7.1f}{r['frames_per_s']:>10,}"
                  f"{r['frames_per_cpu_s']:>14,}{r.get('x_native_cpu', float('nan')):>10.2f}"
                  f"{r.get('x_mcap_floor_cpu', float('nan')):>9.2f}")
        result = {
            "benchmark": "convert_mcap",
            "frames": frames,
            "episodes": ds.num_episodes,
            "features": len(ds.features),
            "privileged": args.privileged,
            "mcap_mb": {k: round(v, 2) for k, v in sizes.items()},
            "source_mb": round(sum(s.bytes for s in ds.manifest.shards) / 1e6, 2),
            "repeats": args.repeats,
            "machine": f"{platform.machine()} {os.cpu_count()} cpu, "
                       f"python {sys.version.split()[0]}",
            "results": rows,
        }
        print(json.dumps(result))
        return result
    finally:
        shutil.rmtree(work, ignore_errors=True)


if __name__ == "__main__":
    main()
