"""Loader throughput: padded paper-style batches and TBPTT chunks against per-frame baselines.

Run:
    python benchmarks/loader.py                     # 1M frames, built once and cached
    python benchmarks/loader.py --frames 200000     # smaller
    python benchmarks/loader.py --rebuild           # rebuild the cached dataset

The dataset is synthetic (``locodata.dataset.synthetic``), the nine paper robots on three terrains,
episode lengths uniform in [200, 1000) frames, with the privileged signals and the applied
(noisy) action the reference sim pipeline stores. It is cached under
``$TMPDIR/locodata-benchmarks/`` (``--cache``).

Measured in a fresh child process (so its peak RSS is the loader's, not the build's):

- ``episodes``: ``Loader(layout="groq57", batch_size=400, normalize=True).sample()``, the paper's
  batches (400 random whole episodes padded to the longest); frames/s counts valid frames;
- ``chunks``: one epoch of ``mode="chunks", window=100`` (400 TBPTT lanes);
- baselines, the same groq57 observation + action assembled frame by frame through a
  map-style ``__getitem__`` and collated into padded episode batches:
  ``arrow`` reads each frame's rows from the shard's arrow table (the way HF ``datasets`` and
  ``LeRobotDataset`` serve frames), ``numpy`` indexes columns already loaded into numpy;
- ``lerobot`` (only when lerobot imports): ``LeRobotDataset.__getitem__`` on a small export;
- the **numpy floor**: the machine's own cost of the same batches when the work is already done
  up front: every frame's normalised observation and action preloaded as numpy arrays, then per
  batch one fancy-index gather of exactly the frames of 400 random episodes and the copy into the
  zeroed padded outputs. ``loader_over_floor`` (CPU seconds) says how close the loader comes
  (goal: at least 0.5).

Peak RSS is the child's maximum resident set over opening the dataset, building the loaders and
drawing their batches (before the baselines run), compared with the dataset's decompressed
frame data (every stored column, as numpy would hold it). The last line printed is one JSON
object with ``frames_per_s``, ``baseline_frames_per_s`` (the arrow per-frame baseline),
``ratio``, ``peak_rss_mb`` and the rest.
"""

from __future__ import annotations

import argparse
import gc
import json
import os
import platform
import resource
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np

GROQ57 = ("joint_pos", "joint_vel", "projected_gravity", "base_ang_vel", "command", "action")
TERRAINS = ("flat", "stairs:0.13", "stairs:0.17")
LENGTHS = (200, 1000)
CACHE_VERSION = 1


def cpu_model() -> str:
    try:
        with open("/proc/cpuinfo") as f:
            for line in f:
                if line.startswith("model name"):
                    return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor()


def peak_rss_mb() -> float:
    """This process's peak resident set (VmHWM: unlike ru_maxrss, not inherited from a parent
    through fork + exec)."""
    try:
        with open("/proc/self/status") as f:
            for line in f:
                if line.startswith("VmHWM:"):
                    return int(line.split()[1]) / 1024
    except OSError:
        pass
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024  # KiB on Linux


# ------------------------------------------------------------------------------- dataset
def dataset_path(cache: Path, frames: int) -> Path:
    return cache / f"loader-{frames}-v{CACHE_VERSION}"


def build(path: Path, frames: int) -> None:
    """Write the synthetic dataset (about ``frames`` frames) at ``path``."""
    from locodata import robots
    from locodata.dataset.synthetic import make_synthetic_dataset

    specs = [r.id for r in robots.resolve("all")]
    groups = len(specs) * len(TERRAINS)
    per_group = max(1, round(frames / (groups * sum(LENGTHS) / 2)))
    make_synthetic_dataset(path, robots=specs, terrains=TERRAINS, episodes_per_group=per_group,
                           length=LENGTHS, privileged=True, seed=0, commit_every=64)
    (path / "benchmark.json").write_text(json.dumps({"frames": frames, "v": CACHE_VERSION}))


def ensure_dataset(cache: Path, frames: int, rebuild: bool) -> tuple[Path, float | None]:
    """The cached dataset, building it when missing, stale or invalid; returns build seconds."""
    import shutil

    import locodata

    path = dataset_path(cache, frames)
    marker = path / "benchmark.json"
    ok = marker.exists() and not rebuild
    if ok:
        ok = not [p for p in locodata.validate(path) if p.severity == "error"]
    if ok:
        return path, None
    if path.exists():
        shutil.rmtree(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    start = time.perf_counter()
    build(path, frames)
    return path, time.perf_counter() - start


def frame_data_bytes(ds: Any) -> int:
    """Decompressed size of every stored frame column (index columns and all features)."""
    from locodata.format.features import FRAME_COLUMNS

    per_frame = 0
    for spec in {**FRAME_COLUMNS, **ds.features}.values():
        per_frame += spec.width * np.dtype(spec.dtype).itemsize
    return per_frame * ds.num_frames


# ----------------------------------------------------------------------------- baselines
class ArrowFrameDataset:
    """Per-frame ``__getitem__`` over the shards' arrow tables (HF datasets / LeRobot style)."""

    def __init__(self, ds: Any) -> None:
        self.specs = ds.features
        shard_ids = sorted({int(s) for s in ds.episodes["shard"].to_pylist()})
        self.tables = {s: ds.shard_columns(s, list(GROQ57)) for s in shard_ids}
        self.shard = np.repeat(ds.episodes["shard"].to_numpy(), ds.lengths)
        offsets = ds.episodes["row_offset"].to_numpy()
        starts = np.concatenate([[0], np.cumsum(ds.lengths)[:-1]])
        flat = np.arange(int(ds.lengths.sum()))
        ep = np.repeat(np.arange(len(ds.lengths)), ds.lengths)
        self.frame = flat - starts[ep]
        self.row = offsets[ep] + self.frame

    def __getitem__(self, i: int) -> dict[str, np.ndarray]:
        from locodata.format.tables import arrow_to_numpy

        f, row = int(self.frame[i]), int(self.row[i])
        back = min(f, 2)
        rows = self.tables[int(self.shard[i])].slice(row - back, back + 1)
        cols = {n: arrow_to_numpy(rows[n], self.specs[n]) for n in GROQ57}
        zero = np.zeros(12, np.float32)
        a1 = cols["action"][back - 1] if back >= 1 else zero
        a2 = cols["action"][back - 2] if back >= 2 else zero
        obs = np.concatenate([cols["joint_pos"][back], cols["joint_vel"][back], a1, a2,
                              cols["projected_gravity"][back], cols["base_ang_vel"][back],
                              cols["command"][back]])
        return {"obs": obs, "action": cols["action"][back]}


class NumpyFrameDataset:
    """Per-frame ``__getitem__`` over columns already loaded into numpy."""

    def __init__(self, ds: Any) -> None:
        self.cols, starts = ds.columns(list(GROQ57))
        ep = np.repeat(np.arange(len(ds.lengths)), ds.lengths)
        self.frame = np.arange(int(starts[-1])) - starts[:-1][ep]
        self.zero = np.zeros(12, np.float32)

    def __getitem__(self, i: int) -> dict[str, np.ndarray]:
        c, f = self.cols, self.frame[i]
        a1 = c["action"][i - 1] if f >= 1 else self.zero
        a2 = c["action"][i - 2] if f >= 2 else self.zero
        obs = np.concatenate([c["joint_pos"][i], c["joint_vel"][i], a1, a2,
                              c["projected_gravity"][i], c["base_ang_vel"][i], c["command"][i]])
        return {"obs": obs, "action": c["action"][i]}


def preloaded_observations(ds: Any, mean: np.ndarray, std: np.ndarray
                           ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The floor's inputs: every frame's normalised groq57 observation and its action, already
    in numpy (``[frames, 57]``, ``[frames, 12]``), and each episode's first row."""
    cols, starts = ds.columns(list(GROQ57))
    n = int(starts[-1])
    ep = np.repeat(np.arange(len(ds.lengths)), ds.lengths)
    frame = np.arange(n) - starts[:-1][ep]
    act = cols["action"].astype(np.float32)
    lag1 = np.where((frame >= 1)[:, None], np.roll(act, 1, axis=0), 0.0)
    lag2 = np.where((frame >= 2)[:, None], np.roll(act, 2, axis=0), 0.0)
    obs = np.concatenate([cols["joint_pos"], cols["joint_vel"], lag1, lag2,
                          cols["projected_gravity"], cols["base_ang_vel"], cols["command"]],
                         axis=1).astype(np.float32)
    obs = (obs - mean) / std
    return np.ascontiguousarray(obs, np.float32), act, starts


def numpy_floor(obs_all: np.ndarray, act_all: np.ndarray, starts: np.ndarray,
                lengths: np.ndarray, rows: np.ndarray) -> tuple[int, float]:
    """The floor of a padded batch: one fancy-index gather of exactly the frames of ``rows``
    from preloaded arrays and the copy into zeroed ``[B, T, ·]`` outputs; (frames, seconds)."""
    begin = time.perf_counter()
    lens = lengths[rows]
    T = int(lens.max())
    obs = np.zeros((len(rows), T, obs_all.shape[1]), np.float32)
    act = np.zeros((len(rows), T, act_all.shape[1]), np.float32)
    mask = np.arange(T)[None, :] < lens[:, None]
    b, t = np.nonzero(mask)
    src = starts[rows][b] + t
    obs[b, t] = obs_all[src]
    act[b, t] = act_all[src]
    return int(len(src)), time.perf_counter() - begin


def per_frame_batches(frames: Any, starts: np.ndarray, lengths: np.ndarray,
                      rows: np.ndarray, mean: np.ndarray, std: np.ndarray) -> tuple[int, float]:
    """Padded, normalised episode batches of ``rows`` built frame by frame; (frames, seconds)."""
    begin = time.perf_counter()
    T = int(lengths[rows].max())
    obs = np.zeros((len(rows), T, 57), np.float32)
    act = np.zeros((len(rows), T, 12), np.float32)
    mask = np.zeros((len(rows), T), bool)
    for b, r in enumerate(rows):
        items = [frames[i] for i in range(int(starts[r]), int(starts[r] + lengths[r]))]
        obs[b, : len(items)] = (np.stack([x["obs"] for x in items]) - mean) / std
        act[b, : len(items)] = np.stack([x["action"] for x in items])
        mask[b, : len(items)] = True
    return int(mask.sum()), time.perf_counter() - begin


def lerobot_frames_per_s(path: Path, episodes: int) -> float | None:
    """``LeRobotDataset.__getitem__`` frames/s on an export of a few episodes (None if absent)."""
    code = (
        "import sys, time, tempfile, importlib.util, pathlib, torch, locodata\n"
        "from locodata.converters.lerobot import to_lerobot\n"
        # CPU torch with a CUDA torchvision wheel: define the ops its import registers fakes for
        "spec = importlib.util.find_spec('torchvision')\n"
        "ext = spec and next(pathlib.Path(spec.origin).parent.glob('_C*.so'), None)\n"
        "try:\n"
        "    torch.ops.load_library(str(ext)) if ext else None\n"
        "except (OSError, RuntimeError):\n"
        "    for op in ('nms', 'qnms'):\n"
        "        torch.library.define(f'torchvision::{op}',"
        " '(Tensor dets, Tensor scores, float iou_threshold) -> Tensor')\n"
        "from lerobot.datasets.lerobot_dataset import LeRobotDataset\n"
        f"ds = locodata.open({str(path)!r})\n"
        f"sub = ds.select(episodes=ds.episode_indices[:{episodes}])\n"
        "out = tempfile.mkdtemp() + '/lr'\n"
        "to_lerobot(sub, out)\n"
        "lr = LeRobotDataset('local/bench', root=out)\n"
        "n = min(len(lr), 3000); lr[0]\n"
        "t = time.perf_counter()\n"
        "for i in range(n): lr[i]\n"
        "print(n / (time.perf_counter() - t))\n"
    )
    env = {**os.environ, "HF_HUB_OFFLINE": "1",
           "HF_HOME": os.environ.get("HF_HOME") or tempfile.mkdtemp(prefix="hf-")}
    try:
        proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                              timeout=600, env=env)
    except subprocess.TimeoutExpired:
        return None
    if proc.returncode != 0:
        print(f"lerobot baseline skipped: {(proc.stderr.strip().splitlines() or ['?'])[-1]}",
              file=sys.stderr)
        return None
    return float(proc.stdout.strip().splitlines()[-1])


# ------------------------------------------------------------------------------- measure
def measure(path: Path, batches: int, window: int, seed: int) -> dict[str, Any]:
    """Everything timed in this (fresh) process; see the module docstring."""
    import locodata

    out: dict[str, Any] = {"rss_start_mb": peak_rss_mb()}
    start = time.perf_counter()
    ds = locodata.open(path)
    loader = ds.loader(layout="groq57", batch_size=400, normalize=True, seed=seed)
    out["loader_build_s"] = time.perf_counter() - start
    out["loader_table_mb"] = loader.nbytes() / 1e6
    loader.sample()  # warm-up
    valid = padded = 0
    start, cpu = time.perf_counter(), time.process_time()
    for _ in range(batches):
        b = loader.sample()
        valid += b.num_frames
        padded += b.mask.size
    out["episodes_s"] = time.perf_counter() - start
    out["frames_per_s"] = valid / out["episodes_s"]
    out["frames_per_cpu_s"] = valid / (time.process_time() - cpu)
    out["episodes_valid_fraction"] = valid / padded
    out["batch_shape"] = list(b.obs.shape)
    del loader, b
    gc.collect()

    start = time.perf_counter()
    chunks = ds.loader(layout="groq57", batch_size=400, mode="chunks", window=window,
                       normalize=True, seed=seed)
    build_s = time.perf_counter() - start
    n = 0
    start, cpu = time.perf_counter(), time.process_time()
    for b in chunks:
        n += b.num_frames
    out["chunks_epoch_s"] = time.perf_counter() - start
    out["chunks_frames_per_cpu_s"] = n / (time.process_time() - cpu)
    out["chunks_build_s"] = build_s
    out["chunks_frames_per_s"] = n / out["chunks_epoch_s"]
    out["chunks_frames"] = n
    del chunks, b
    gc.collect()
    out["peak_rss_mb"] = peak_rss_mb()

    stats = ds.stats["global"]
    mean = np.concatenate([stats[f]["mean"] for f in ("joint_pos", "joint_vel", "action",
                           "action", "projected_gravity", "base_ang_vel", "command")])
    std = np.concatenate([stats[f]["std"] for f in ("joint_pos", "joint_vel", "action",
                          "action", "projected_gravity", "base_ang_vel", "command")])
    std = np.maximum(std, 1e-6).astype(np.float32)
    starts = np.concatenate([[0], np.cumsum(ds.lengths)])
    rng = np.random.default_rng(seed)
    obs_all, act_all, _ = preloaded_observations(ds, mean, std)
    numpy_floor(obs_all, act_all, starts, ds.lengths, rng.choice(len(ds.lengths), 400))  # warm
    got = 0
    cpu = time.process_time()
    wall = time.perf_counter()
    for _ in range(batches):
        rows = rng.choice(len(ds.lengths), size=400, replace=True)
        got += numpy_floor(obs_all, act_all, starts, ds.lengths, rows)[0]
    out["floor_frames_per_s"] = got / (time.perf_counter() - wall)
    out["floor_frames_per_cpu_s"] = got / (time.process_time() - cpu)
    del obs_all, act_all
    gc.collect()
    for name, cls, count in (("numpy", NumpyFrameDataset, 48), ("arrow", ArrowFrameDataset, 8)):
        frames = cls(ds)
        rows = rng.choice(len(ds.lengths), size=count, replace=False)
        per_frame_batches(frames, starts, ds.lengths, rows[:1], mean, std)  # warm-up
        cpu = time.process_time()
        got, secs = per_frame_batches(frames, starts, ds.lengths, rows, mean, std)
        out[f"{name}_getitem_frames_per_s"] = got / secs
        out[f"{name}_getitem_frames_per_cpu_s"] = got / (time.process_time() - cpu)
        del frames
        gc.collect()
    out["data_mb"] = frame_data_bytes(ds) / 1e6
    out["disk_mb"] = sum(s.bytes for s in ds.manifest.shards) / 1e6
    out["frames"] = ds.num_frames
    out["episodes"] = ds.num_episodes
    out["robots"] = len(ds.robots)
    return out


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--frames", type=int, default=1_000_000)
    parser.add_argument("--cache", type=Path,
                        default=Path(tempfile.gettempdir()) / "locodata-benchmarks")
    parser.add_argument("--rebuild", action="store_true")
    parser.add_argument("--batches", type=int, default=8, help="timed paper-style batches")
    parser.add_argument("--window", type=int, default=100, help="TBPTT chunk length")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--no-lerobot", action="store_true")
    parser.add_argument("--measure", type=Path, help=argparse.SUPPRESS)
    args = parser.parse_args(argv)
    if args.measure is not None:  # the child
        print(json.dumps(measure(args.measure, args.batches, args.window, args.seed)))
        return 0

    path, build_s = ensure_dataset(args.cache, args.frames, args.rebuild)
    child = subprocess.run(
        [sys.executable, __file__, "--measure", str(path), "--batches", str(args.batches),
         "--window", str(args.window), "--seed", str(args.seed)],
        capture_output=True, text=True, check=False,
    )
    if child.returncode != 0:
        print(child.stderr, file=sys.stderr)
        return child.returncode
    m = json.loads(child.stdout.strip().splitlines()[-1])
    lerobot = None if args.no_lerobot else lerobot_frames_per_s(path, episodes=4)

    base = m["arrow_getitem_frames_per_s"]
    rows = [
        ("dataset", f"{m['frames']} frames, {m['episodes']} episodes, {m['robots']} robots,"
                    f" {m['disk_mb']:.0f} MB on disk, {m['data_mb']:.0f} MB decompressed"
                    + (f" (built in {build_s:.0f} s)" if build_s else " (cached)")),
        ("episodes B=400 (paper)", f"{m['frames_per_s']:,.0f} frames/s"
                                   f" ({m['frames_per_cpu_s']:,.0f} per CPU-second),"
                                   f" batch {m['batch_shape']},"
                                   f" {m['episodes_valid_fraction']:.0%} valid"),
        (f"chunks B=400 T={args.window}", f"{m['chunks_frames_per_s']:,.0f} frames/s"
                                          f" ({m['chunks_frames_per_cpu_s']:,.0f} per CPU-s)"),
        ("loader build", f"{m['loader_build_s']:.2f} s, table {m['loader_table_mb']:.0f} MB"),
        ("per-frame getitem, arrow", f"{base:,.0f} frames/s"
                                     f" ({m['arrow_getitem_frames_per_cpu_s']:,.0f} per CPU-s)"),
        ("per-frame getitem, numpy", f"{m['numpy_getitem_frames_per_s']:,.0f} frames/s"
                                     f" ({m['numpy_getitem_frames_per_cpu_s']:,.0f} per CPU-s)"),
        ("LeRobotDataset getitem",
         "not measured" if lerobot is None else f"{lerobot:,.0f} frames/s"),
        ("ratio episodes / arrow getitem", f"{m['frames_per_s'] / base:,.0f}x"),
        ("ratio episodes / numpy getitem",
         f"{m['frames_per_s'] / m['numpy_getitem_frames_per_s']:,.1f}x"),
        ("numpy floor (gather + pad)", f"{m['floor_frames_per_s']:,.0f} frames/s"
                                      f" ({m['floor_frames_per_cpu_s']:,.0f} per CPU-s)"),
        ("loader / numpy floor (CPU)",
         f"{m['frames_per_cpu_s'] / m['floor_frames_per_cpu_s']:.2f} (goal >= 0.5)"),
        ("peak RSS",
         f"{m['peak_rss_mb']:.0f} MB = {m['peak_rss_mb'] / m['data_mb']:.2f}x the data"),
    ]
    for k, v in rows:
        print(f"{k:34s} {v}")
    load = os.getloadavg()[0] if hasattr(os, "getloadavg") else float("nan")
    print(f"machine: {platform.machine()} {cpu_model()}, {os.cpu_count()} CPUs, load average"
          f" {load:.1f}, python {platform.python_version()}")
    result = {
        "frames_per_s": round(m["frames_per_s"]),
        "baseline_frames_per_s": round(base),
        "ratio": round(m["frames_per_s"] / base, 1),
        "peak_rss_mb": round(m["peak_rss_mb"], 1),
        "frames_per_cpu_s": round(m["frames_per_cpu_s"]),
        "chunks_frames_per_s": round(m["chunks_frames_per_s"]),
        "chunks_frames_per_cpu_s": round(m["chunks_frames_per_cpu_s"]),
        "numpy_getitem_frames_per_s": round(m["numpy_getitem_frames_per_s"]),
        "ratio_vs_numpy_getitem": round(m["frames_per_s"] / m["numpy_getitem_frames_per_s"], 2),
        "lerobot_getitem_frames_per_s": None if lerobot is None else round(lerobot),
        "floor_frames_per_s": round(m["floor_frames_per_s"]),
        "floor_frames_per_cpu_s": round(m["floor_frames_per_cpu_s"]),
        "loader_over_floor": round(m["frames_per_cpu_s"] / m["floor_frames_per_cpu_s"], 3),
        "data_mb": round(m["data_mb"], 1),
        "disk_mb": round(m["disk_mb"], 1),
        "rss_over_data": round(m["peak_rss_mb"] / m["data_mb"], 3),
        "frames": m["frames"],
        "episodes": m["episodes"],
    }
    print(json.dumps(result))
    return 0


if __name__ == "__main__":
    sys.exit(main())
