"""Closed-loop evaluation throughput: batched policy steps vs one policy per episode.

Trains a tiny GRoQ-LoCO run on synthetic data (seconds), then evaluates it on Go1 on flat
ground for ``--episodes`` episodes of ``--seconds`` with ``batch=1`` (one ``Policy.step`` per
episode per control step) and ``batch=--batch`` (one batched step for all of them), and runs
the same number of env steps with zero actions as the physics-only baseline, all in this run.
A policy that falls ends its episode early, so control steps per second (not episodes) are
compared.

    python benchmarks/eval.py [--episodes 8] [--seconds 4] [--batch 8] [--window 100]

Final line: JSON with ``env_steps_per_s`` (physics + observation only), ``eval_steps_per_s``
for both batch sizes and ``speedup`` (batched / unbatched).
"""

from __future__ import annotations

import argparse
import json
import tempfile
import time
from pathlib import Path


def _train_tiny(root: Path, window: int) -> Path:
    from locodata.bc import TrainConfig, train
    from locodata.dataset.synthetic import make_synthetic_dataset

    data = make_synthetic_dataset(root / "syn", robots=["go1", "b2"], terrains=["flat"],
                                  episodes_per_group=4, length=(60, 120), seed=0)
    run = root / "run"
    train(TrainConfig(data=str(data.root), out=str(run), steps=2, batch=8, warmup=1,
                      window=window, threads=1, save_every=2, log_every=1))
    return run


def _env_only(steps: int) -> float:
    import numpy as np

    from locodata.sim import LocoEnv

    env = LocoEnv("go1", "flat", episode_seconds=1e6)
    env.reset(seed=0)
    zero = np.zeros(12)
    t = time.perf_counter()
    for _ in range(steps):
        env.step(zero)
    return steps / (time.perf_counter() - t)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--episodes", type=int, default=8)
    ap.add_argument("--seconds", type=float, default=4.0)
    ap.add_argument("--batch", type=int, default=8)
    ap.add_argument("--window", type=int, default=100)
    args = ap.parse_args()

    import torch

    from locodata.eval.evaluate import evaluate

    torch.set_num_threads(1)
    with tempfile.TemporaryDirectory() as tmp:
        run = _train_tiny(Path(tmp), args.window)
        rates = {}
        for batch in (1, args.batch):
            t = time.perf_counter()
            res = evaluate(run, "go1", "flat", episodes=args.episodes, seconds=args.seconds,
                           batch=batch, attention="none")
            dt = time.perf_counter() - t
            steps = sum(e.steps for e in res.episodes)
            rates[batch] = steps / dt
            print(f"batch {batch:>3}: {steps} control steps in {dt:.2f} s ="
                  f" {rates[batch]:,.0f} steps/s")
        env_rate = _env_only(2000)
        print(f"env only (zero action): {env_rate:,.0f} steps/s")
    out = {"env_steps_per_s": round(env_rate, 1),
           "eval_steps_per_s_batch1": round(rates[1], 1),
           f"eval_steps_per_s_batch{args.batch}": round(rates[args.batch], 1),
           "speedup": round(rates[args.batch] / rates[1], 3),
           "batched_vs_env_only": round(rates[args.batch] / env_rate, 3)}
    print(json.dumps(out))


if __name__ == "__main__":
    main()
