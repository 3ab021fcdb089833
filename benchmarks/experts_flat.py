"""Flat-ground expert quality: the built-in trot's success and speed tracking per robot.

Run:
    python benchmarks/experts_flat.py                  # training robots, 10 × 20 s per cell
    python benchmarks/experts_flat.py --episodes 20 --noise 0.2
    python benchmarks/experts_flat.py --robots go1 --speeds 1.0 --episodes 2 --others ""

Each episode is a seeded LocoEnv episode (random start offset and gait phase) on ``flat``,
commanded ``(v, 0, 0)`` for ``--seconds`` at the 50 Hz control rate (target held 20 ms), with
DART noise ``--noise`` on the applied action (0 = the expert alone) and, with ``--pushes``,
random trunk pushes (Δv 0.2–0.5 m/s every 2–4 s). Per robot × speed it
reports: ``no_fall`` (the issue's success: the episode ran its full time without a fall),
``env_success`` (LocoEnv's flat success: no fall and mean speed within 25 % of the command),
mean forward speed in the heading frame after a 1 s warm-up, and the mean relative speed
error ``|v̄ − v| / v`` over episodes without a fall. Targets for go1, aliengo, stoch3 and b2:
``no_fall ≥ 0.95`` and speed error ``≤ 0.10`` at 0.5 and 1.0 m/s. ``--others`` (default: the
five other paper robots and ``random:3``) runs ``--other-episodes`` each at the same speeds.

The last line is one JSON object: every cell plus ``targets_met``.
"""

from __future__ import annotations

import argparse
import json
import multiprocessing as mp
import sys
import time

import numpy as np


def run_episode(task: tuple) -> dict:
    from locodata import robots
    from locodata.collect.config import episode_seed
    from locodata.experts import make_expert
    from locodata.sim import LocoEnv

    robot_id, speed, k, seconds, noise, pushes = task
    spec = robots.get(robot_id)
    env = LocoEnv(spec, "flat", command=(speed, 0.0, 0.0), episode_seconds=seconds,
                  action_noise=noise, pushes=pushes)
    expert = make_expert("trot", spec, env.terrain)
    seed = episode_seed(0, robot_id, f"flat@{speed}", k)
    obs, info = env.reset(seed=seed)
    expert.reset(spec, env.terrain, seed=seed)
    while True:
        obs, _, terminated, truncated, info = env.step(expert.act(obs, info["privileged"]))
        if terminated or truncated:
            break
    return {"robot": robot_id, "speed": speed, "fell": env.termination == "fall",
            "success": bool(env.success), "vx": float(env.mean_velocity[0]),
            "steps": env._steps}


def summarise(rows: list[dict]) -> list[dict]:
    cells: dict[tuple[str, float], list[dict]] = {}
    for r in rows:
        cells.setdefault((r["robot"], r["speed"]), []).append(r)
    out = []
    for (robot, speed), eps in cells.items():
        standing = [e for e in eps if not e["fell"]]
        errors = [abs(e["vx"] - speed) / speed for e in standing]
        out.append({
            "robot": robot, "speed": speed, "episodes": len(eps),
            "no_fall": round(len(standing) / len(eps), 3),
            "env_success": round(sum(e["success"] for e in eps) / len(eps), 3),
            "mean_vx": round(float(np.mean([e["vx"] for e in standing])) if standing else 0, 3),
            "speed_error": round(float(np.mean(errors)), 3) if errors else None,
            "max_speed_error": round(float(np.max(errors)), 3) if errors else None,
        })
    return out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--robots", default="go1,aliengo,stoch3,b2")
    parser.add_argument("--speeds", default="0.5,1.0")
    parser.add_argument("--episodes", type=int, default=10)
    parser.add_argument("--seconds", type=float, default=20.0)
    parser.add_argument("--noise", type=float, default=0.0)
    parser.add_argument("--pushes", action="store_true", help="random trunk pushes")
    parser.add_argument("--others", default="a1,b1,stoch5,lite3,x30,random:3")
    parser.add_argument("--other-episodes", type=int, default=2)
    parser.add_argument("--workers", type=int, default=2)
    args = parser.parse_args()

    from locodata import robots

    speeds = [float(s) for s in args.speeds.split(",")]
    training = [r.id for r in robots.resolve(args.robots)]
    others = [r.id for r in robots.resolve(args.others)] if args.others else []
    tasks = [(r, v, k, args.seconds, args.noise, args.pushes)
             for r in training for v in speeds for k in range(args.episodes)]
    tasks += [(r, v, k, args.seconds, args.noise, args.pushes)
              for r in others for v in speeds for k in range(args.other_episodes)]
    started = time.perf_counter()
    if args.workers > 1:
        with mp.get_context("fork").Pool(args.workers) as pool:
            rows = pool.map(run_episode, tasks, chunksize=1)
    else:
        rows = [run_episode(t) for t in tasks]
    elapsed = time.perf_counter() - started
    cells = summarise(rows)
    print(f"{'robot':10s} {'v':>4s} {'eps':>4s} {'no_fall':>8s} {'env_succ':>8s} "
          f"{'mean_vx':>8s} {'err%':>6s} {'max%':>6s}")
    for c in cells:
        err = "-" if c["speed_error"] is None else f"{100 * c['speed_error']:.1f}"
        mx = "-" if c["max_speed_error"] is None else f"{100 * c['max_speed_error']:.1f}"
        print(f"{c['robot']:10s} {c['speed']:4.1f} {c['episodes']:4d} {c['no_fall']:8.2f} "
              f"{c['env_success']:8.2f} {c['mean_vx']:8.3f} {err:>6s} {mx:>6s}")
    target = [c for c in cells if c["robot"] in training]
    met = all(c["no_fall"] >= 0.95 and c["speed_error"] is not None
              and c["speed_error"] <= 0.10 for c in target)
    sim_s = sum(r["steps"] for r in rows) * 0.02
    print(f"{len(rows)} episodes, {sim_s:.0f} simulated s in {elapsed:.0f} s wall; "
          f"training-robot targets met: {met}")
    print(json.dumps({"cells": cells, "targets_met": met, "noise": args.noise,
                      "pushes": args.pushes,
                      "seconds": args.seconds, "episodes": args.episodes,
                      "wall_s": round(elapsed, 1)}))


if __name__ == "__main__":
    sys.exit(main())
