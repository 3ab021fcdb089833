"""How cost grows: loader, collection and training throughput as the work gets bigger.

Run:
    python benchmarks/scaling.py                         # 0.1, 1 and 10 M frames; ~10 minutes
    python benchmarks/scaling.py --frames 100000,1000000 --plot /tmp/s.png --markdown /tmp/s.md

Three sweeps, each point measured by the benchmark that owns that path, in a fresh process:

- **loader**: frames/s of the paper's batches (``Loader(layout="groq57", batch_size=400)``),
  per CPU-second, and the peak RSS of the loading process against the decompressed data, at
  each dataset size (``benchmarks/loader.py --frames N``; datasets are built once and cached);
- **collection**: wall physics steps/s of ``locodata collect`` (the trot on go1 and b2, flat
  ground) with 1 and 2 worker processes (``benchmarks/collect.py --workers 1,2``); one env per
  worker, which is how collection runs;
- **training**: frames/s of the chunk-parallel trainer (forward, backward, Adam; one thread, the
  paper's model) at batch 50, 100 and 400 episodes, on the synthetic set of ``benchmarks/bc.py``.

It prints a markdown table (``--markdown`` also writes it to a file), draws the three sweeps
into one PNG (``--plot``; needs matplotlib) and ends with one JSON line.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import tempfile
import time
from pathlib import Path

HERE = Path(__file__).resolve().parent


def _json_tail(cmd: list[str], timeout: float) -> dict:
    proc = subprocess.run(cmd, capture_output=True, text=True, timeout=timeout, check=False)
    if proc.returncode != 0:
        raise SystemExit(f"{' '.join(cmd)} failed:\n{proc.stderr[-2000:]}")
    return json.loads(proc.stdout.strip().splitlines()[-1])


def loader_sweep(sizes: list[int]) -> list[dict]:
    out = []
    for n in sizes:
        m = _json_tail([sys.executable, str(HERE / "loader.py"), "--frames", str(n),
                        "--no-lerobot"], timeout=3600)
        out.append({"frames": m["frames"], "frames_per_s": m["frames_per_s"],
                    "frames_per_cpu_s": m["frames_per_cpu_s"], "peak_rss_mb": m["peak_rss_mb"],
                    "rss_over_data": m["rss_over_data"], "loader_over_floor":
                    m.get("loader_over_floor")})
        print(f"loader {m['frames']:>10,} frames: {m['frames_per_cpu_s']:>12,} frames per"
              f" CPU-s, peak RSS {m['peak_rss_mb']:,.0f} MB", flush=True)
    return out


def collection_sweep(workers: list[int]) -> list[dict]:
    m = _json_tail([sys.executable, str(HERE / "collect.py"), "--workers",
                    ",".join(map(str, workers))], timeout=3600)
    out = [{"workers": int(w), "envs_per_worker": 1, "steps_per_s": s}
           for w, s in m["wall_steps_per_s_by_workers"].items()]
    for row in out:
        print(f"collect {row['workers']} worker(s): {row['steps_per_s']:,.0f} physics steps/s",
              flush=True)
    return out


def training_sweep(batches: list[int], epochs: int) -> list[dict]:
    import numpy as np
    import torch

    from locodata.bc import AdaptiveLoss, GroqLoco, GroqLocoConfig
    from locodata.bc.training.epoch import EpochBatch, train_on_batch
    from locodata.dataset.loader import Loader
    from locodata.dataset.synthetic import make_synthetic_dataset

    torch.set_num_threads(1)
    out = []
    with tempfile.TemporaryDirectory(prefix="locodata-bench-scaling-") as tmp:
        ds = make_synthetic_dataset(Path(tmp) / "ds", robots=["go1", "aliengo", "stoch3", "b2"],
                                    terrains=["flat", "stairs:0.13", "stairs:0.17"],
                                    episodes_per_group=max(12, -(-max(batches) // 12)),
                                    length=(100, 500), seed=0)
        for batch in batches:
            torch.manual_seed(0)
            model, loss = GroqLoco(GroqLocoConfig()), AdaptiveLoss(12)
            opt = torch.optim.Adam([*model.parameters(), *loss.parameters()], lr=1e-3)
            loader = Loader(ds, batch_size=batch, normalize=True, seed=0)
            frames, cpu = 0, 0.0
            for epoch in range(epochs):
                b = EpochBatch.from_loader(loader.sample(np.random.default_rng([0, epoch])))
                start = time.thread_time()
                frames += train_on_batch(model, loss, opt, b, tbptt=20, warm=False).frames
                cpu += time.thread_time() - start
            out.append({"batch": batch, "frames_per_s": frames / cpu, "frames": frames})
            print(f"train batch {batch:>4}: {frames / cpu:,.0f} frames/s", flush=True)
    return out


def markdown(loader: list[dict], collect: list[dict], train: list[dict]) -> str:
    lines = ["| sweep | size | throughput | memory |", "|---|---|---|---|"]
    for r in loader:
        lines.append(f"| loader, paper batches | {r['frames']:,} frames |"
                     f" {r['frames_per_cpu_s']:,} frames per CPU-s |"
                     f" peak RSS {r['peak_rss_mb']:,.0f} MB ({r['rss_over_data']:.2f}× the data) |")
    for r in collect:
        lines.append(f"| collection, trot on flat | {r['workers']} worker(s) ×"
                     f" {r['envs_per_worker']} env | {r['steps_per_s']:,.0f} physics steps/s"
                     " (wall) | |")
    for r in train:
        lines.append(f"| training, paper model | batch {r['batch']} |"
                     f" {r['frames_per_s']:,.0f} frames/s (1 thread) | |")
    return "\n".join(lines) + "\n"


def plot(loader: list[dict], collect: list[dict], train: list[dict], path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    from matplotlib.figure import Figure

    fig = Figure(figsize=(12, 3.6), layout="constrained")
    ax1, ax2, ax3 = fig.subplots(1, 3)
    x = [r["frames"] for r in loader]
    ax1.plot(x, [r["frames_per_cpu_s"] / 1e6 for r in loader], "o-", label="frames per CPU-s")
    ax1.set_xscale("log")
    ax1.set_xlabel("dataset frames")
    ax1.set_ylabel("M frames per CPU-second")
    ax1.set_title("loader, paper batches (B = 400)")
    twin = ax1.twinx()
    twin.plot(x, [r["peak_rss_mb"] / 1e3 for r in loader], "s--", color="tab:red")
    twin.set_ylabel("peak RSS (GB)", color="tab:red")
    ax2.bar([str(r["workers"]) for r in collect], [r["steps_per_s"] / 1e3 for r in collect])
    ax2.set_xlabel("worker processes (1 env each)")
    ax2.set_ylabel("k physics steps/s (wall)")
    ax2.set_title("collection, trot on flat")
    ax3.plot([r["batch"] for r in train], [r["frames_per_s"] / 1e3 for r in train], "o-")
    ax3.set_xlabel("batch (episodes)")
    ax3.set_ylabel("k frames/s (1 thread)")
    ax3.set_title("training, paper model")
    fig.savefig(path, dpi=90)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--frames", default="100000,1000000,10000000")
    parser.add_argument("--workers", default="1,2")
    parser.add_argument("--batches", default="50,100,400")
    parser.add_argument("--epochs", type=int, default=2, help="timed batches per training point")
    parser.add_argument("--plot", type=Path, help="write the PNG here")
    parser.add_argument("--markdown", type=Path, help="write the table here")
    args = parser.parse_args(argv)
    loader = loader_sweep([int(v) for v in args.frames.split(",")])
    collect = collection_sweep([int(v) for v in args.workers.split(",")])
    train = training_sweep([int(v) for v in args.batches.split(",")], args.epochs)
    table = markdown(loader, collect, train)
    print(table)
    if args.markdown:
        args.markdown.write_text(table)
    if args.plot:
        plot(loader, collect, train, args.plot)
    print(json.dumps({"loader": loader, "collect": collect, "train": train}))
    return 0


if __name__ == "__main__":
    sys.exit(main())
