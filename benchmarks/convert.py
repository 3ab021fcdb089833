"""Converter throughput on a 100k-frame synthetic dataset: MB/s and frames/s each way.

Run:
    python benchmarks/convert.py                 # 100 episodes x 1000 frames, privileged signals
    python benchmarks/convert.py --frames 20000  # smaller (whole groups of 20 x 1000 frames)

Measured (best of ``--repeats``):

- baseline: read every locodata shard with pyarrow and write it again (zstd), the cost of just
  moving the bytes; every other row reports its time as a ratio to this one;
- lerobot-export: ``to_lerobot`` (locodata -> LeRobot v3.0);
- lerobot-import: ``from_lerobot`` of that export (LeRobot -> locodata, lossless path);
- hf-export: ``to_hf_dataset`` (locodata -> in-memory ``datasets.Dataset``);
- hf-read: ``datasets.load_dataset("parquet", data_files=shards)`` (HF reads locodata shards,
  including its arrow-cache conversion, into a fresh cache);
- mcap-*: :func:`bench_mcap`, the hook for the MCAP converters (runs when
  ``locodata.converters.mcap.convert`` imports).

MB/s is the size of the locodata shards on disk divided by the time; frames/s is frames / time.
The last line printed is one JSON object with every number.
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
from typing import Any

import pyarrow.parquet as pq


def timed(fn: Callable[[], Any], repeats: int, reset: Callable[[], None] | None = None) -> float:
    """Best wall time of ``repeats`` calls of ``fn`` (``reset`` runs before each, untimed)."""
    best = float("inf")
    for _ in range(repeats):
        if reset is not None:
            reset()
        start = time.perf_counter()
        fn()
        best = min(best, time.perf_counter() - start)
    return best


def folder_mb(path: Path) -> float:
    return sum(f.stat().st_size for f in path.rglob("*") if f.is_file()) / 1e6


def make_source(root: Path, frames: int) -> Any:
    from locodata.dataset.synthetic import make_synthetic_dataset

    robots = ["go1", "aliengo", "stoch3", "b2"]
    terrains = ["flat", "stairs:0.13", "stairs:0.17", "slope:25", "rough-slope:40"]
    length = 1000
    per_group = max(1, round(frames / (length * len(robots) * len(terrains))))
    return make_synthetic_dataset(
        root,
        robots=robots,
        terrains=terrains,
        episodes_per_group=per_group,
        length=length,
        privileged=True,
        seed=0,
    )


def bench_baseline(ds: Any, work: Path, repeats: int) -> float:
    files = [Path(ds.root) / s.path for s in ds.manifest.shards]
    out = work / "baseline"

    def copy() -> None:
        out.mkdir(exist_ok=True)
        for f in files:
            pq.write_table(pq.read_table(f), out / f.name, compression="zstd")

    return timed(copy, repeats, lambda: shutil.rmtree(out, ignore_errors=True))


def bench_lerobot(ds: Any, work: Path, repeats: int) -> dict[str, float]:
    from locodata.converters.lerobot import from_lerobot, to_lerobot

    lr, back = work / "lerobot", work / "lerobot-back"
    t_out = timed(lambda: to_lerobot(ds, lr, overwrite=True), repeats)
    t_in = timed(lambda: from_lerobot(lr, back, overwrite=True), repeats)
    return {"lerobot-export": t_out, "lerobot-import": t_in, "lerobot_mb": folder_mb(lr)}


def bench_hf(ds: Any, work: Path, repeats: int) -> dict[str, float]:
    os.environ["HF_HUB_OFFLINE"] = "1"
    cache = work / "hf-cache"
    os.environ["HF_HOME"] = str(cache)
    import datasets

    from locodata.converters.hf import shard_files, to_hf_dataset

    files = shard_files(ds)
    t_out = timed(lambda: to_hf_dataset(ds), repeats)

    def read() -> None:
        datasets.load_dataset("parquet", data_files=files, split="train", cache_dir=str(cache))

    t_read = timed(read, repeats, lambda: shutil.rmtree(cache, ignore_errors=True))
    return {"hf-export": t_out, "hf-read": t_read}


def bench_mcap(ds: Any, work: Path, repeats: int) -> dict[str, float]:
    """Hook for the MCAP converters: time ``to_mcap`` (both profiles) and ``from_mcap``.

    Returns ``{row name: seconds}``; an empty dict when ``locodata.converters.mcap.convert`` is not
    importable (the rows are then reported as not measured).
    """
    try:
        from locodata.converters.mcap import from_mcap, to_mcap
    except ImportError:
        return {}
    out: dict[str, float] = {}
    for profile in ("json", "ros2"):
        target = work / f"mcap-{profile}"
        out[f"mcap-{profile}-export"] = timed(
            lambda t=target, p=profile: to_mcap(ds, t, profile=p),
            repeats,
            lambda t=target: shutil.rmtree(t, ignore_errors=True),
        )
        back = work / f"mcap-{profile}-back"
        out[f"mcap-{profile}-import"] = timed(
            lambda t=target, b=back: from_mcap(t, b, fps=ds.fps),
            repeats,
            lambda b=back: shutil.rmtree(b, ignore_errors=True),
        )
    return out


def main(argv: list[str] | None = None) -> dict[str, Any]:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--frames", type=int, default=100_000)
    parser.add_argument("--repeats", type=int, default=2)
    parser.add_argument("--skip-mcap", action="store_true")
    args = parser.parse_args(argv)
    work = Path(tempfile.mkdtemp(prefix="locodata-bench-convert-"))
    try:
        t0 = time.perf_counter()
        ds = make_source(work / "src", args.frames)
        print(
            f"source: {ds.num_episodes} episodes, {ds.num_frames} frames, "
            f"{len(ds.features)} features, made in {time.perf_counter() - t0:.1f}s"
        )
        src_mb = sum(s.bytes for s in ds.manifest.shards) / 1e6
        times: dict[str, float] = {"baseline": bench_baseline(ds, work, args.repeats)}
        extra = bench_lerobot(ds, work, args.repeats)
        lerobot_mb = extra.pop("lerobot_mb")
        times.update(extra)
        times.update(bench_hf(ds, work, args.repeats))
        mcap = {} if args.skip_mcap else bench_mcap(ds, work, args.repeats)
        times.update(mcap)
        rows = {}
        print(f"{'conversion':<20}{'seconds':>9}{'MB/s':>9}{'frames/s':>12}{'x baseline':>12}")
        for name, sec in times.items():
            rows[name] = {
                "seconds": round(sec, 4),
                "mb_per_s": round(src_mb / sec, 2),
                "frames_per_s": round(ds.num_frames / sec),
                "ratio_to_baseline": round(sec / times["baseline"], 2),
            }
            r = rows[name]
            print(
                f"{name:<20}{r['seconds']:>9.3f}{r['mb_per_s']:>9.1f}{r['frames_per_s']:>12,}"
                f"{r['ratio_to_baseline']:>12.2f}"
            )
        result = {
            "benchmark": "convert",
            "frames": ds.num_frames,
            "episodes": ds.num_episodes,
            "source_mb": round(src_mb, 2),
            "lerobot_mb": round(lerobot_mb, 2),
            "repeats": args.repeats,
            "machine": f"{platform.machine()} {os.cpu_count()} cpu, "
            f"python {sys.version.split()[0]}",
            "results": rows,
            "mcap_measured": bool(mcap),
        }
        print(json.dumps(result))
        return result
    finally:
        shutil.rmtree(work, ignore_errors=True)


if __name__ == "__main__":
    main()
