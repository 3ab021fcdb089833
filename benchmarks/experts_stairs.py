"""Stair expert benchmark: success over robots × stair heights (and slopes) × seeded episodes.

Each episode runs ``LocoEnv`` with the env's seeded start offset (x in one tread, y ±5 cm,
yaw ±0.05 rad) and the expert's seeded gait phase (which leg of the crawl moves first, or
the trot's clock). ``--expert auto`` (the default) runs what ``locodata collect`` would: the
trot's stairs mode inside its measured envelope, the ``stairs`` crawl elsewhere; the table's
``expert`` column says which ran.
Success = all four feet on the top landing (all 8 steps climbed, or the slope's far end)
with no fall within ``--seconds``. Every finished episode is appended to a JSONL file, so a
long run can be stopped and continued with the same command (``--resume`` is the default;
``--fresh`` starts over; a record is reused only under the same configuration key, which
hashes the expert's parameters, the code of ``locodata/sim`` and ``locodata/experts``, the
robots and terrains, and the physics engine release).
The baseline measured in the same run is the flat-ground trot (``trot`` with its stairs mode
off) on the same cells, stairs and slopes (fewer seeds, ``--baseline-seeds``), and raw
``mj_step`` on the same model for the cost. The final line is a JSON object.

Usage:
    python benchmarks/experts_stairs.py                      # training robots, 13/17 cm, 20 seeds
    python benchmarks/experts_stairs.py --robots all --heights 0.13,0.17,0.21,0.25,0.29 \
        --slopes 25,30,40 --seeds 20 --workers 2 --jsonl /tmp/stairs.jsonl
"""

from __future__ import annotations

import argparse
import hashlib
import json
import multiprocessing as mp
import sys
import time
from collections import defaultdict
from pathlib import Path
from typing import Any

DEFAULT_JSONL = Path(__file__).resolve().parent / "results" / "experts_stairs.jsonl"
#: The baseline is the flat-ground trot: the trot with its stairs mode off.
BASELINE_PARAMS = {"trot": {"stairs": False}}


def run_episode(robot: str, terrain: str, seed: int, expert: str, seconds: float,
                params: dict[str, Any], noise: float = 0.0,
                command: float = 0.2) -> dict[str, Any]:
    """Run one episode; returns its record (success, termination, speed, cost)."""
    import numpy as np

    from locodata.experts import make_expert
    from locodata.experts.episode_control import EpisodeRecorder, run_expert_episode
    from locodata.sim import LocoEnv

    env = LocoEnv(robot, terrain, command=(command, 0.0, 0.0), episode_seconds=seconds,
                  action_noise=noise)
    agent = make_expert(expert, env.robot, env.terrain, **params)
    obs, info = env.reset(seed=seed)
    agent.reset(env.robot, env.terrain, seed=seed)
    priv = info["privileged"]
    x0 = float(priv["base_pos"][0])

    class Timed(EpisodeRecorder):
        """Steps the env; the time outside ``env.step`` is the expert's (its search too)."""

        env_s = 0.0

        def step(self, action):
            t0 = time.perf_counter()
            obs, _, terminated, truncated, info = env.step(action)
            self.env_s += time.perf_counter() - t0
            return obs, info["privileged"], terminated or truncated

    recorder = Timed()
    start = time.perf_counter()
    control = run_expert_episode(env, agent, obs, priv, recorder)
    wall = time.perf_counter() - start
    steps = env.steps
    simulated = steps + (control.steps_given_up if control else 0)
    expert_s = wall - recorder.env_s
    priv = env.observation()[1]
    feet = np.asarray(priv["foot_pos"]).reshape(4, 3)
    sim_time = steps * env.dt
    return {
        "robot": robot, "terrain": terrain, "seed": seed, "expert": expert,
        "success": bool(env.success), "termination": str(env.termination),
        "sim_time": round(sim_time, 2),
        "mean_vx": round(float(np.asarray(priv["base_pos"])[0] - x0) / max(sim_time, 1e-9), 4),
        "start_x": env.perturbation["start"]["x"],
        "rear_foot_x": round(float(feet[2:, 0].min()), 3),
        "goal_x": env.terrain.goal_x,
        "expert_us": round(1e6 * expert_s / max(steps, 1), 1),
        "expert_used": agent.name,
        "rewinds": control.rewinds if control else 0,
        "steps_given_up": control.steps_given_up if control else 0,
        "simulated_x": round(simulated / max(steps, 1), 3),
        "wall_s": round(wall, 2),
    }


def _run(task: tuple) -> dict[str, Any]:
    robot, terrain, seed, expert, seconds, params, noise, key, command = task
    try:
        rec = run_episode(robot, terrain, seed, expert, seconds, params, noise, command)
    except Exception as exc:  # noqa: BLE001 - an episode that crashes is a recorded failure
        rec = {"robot": robot, "terrain": terrain, "seed": seed, "expert": expert,
               "success": False, "termination": f"error: {' '.join(str(exc).split())[:200]}"}
    rec["key"] = key
    return rec


def physics_cost(robot: str, terrain: str, steps: int = 400) -> float:
    """Raw ``mj_step`` cost (µs) of one 20 ms control step (4 physics steps) on the model."""
    import mujoco

    from locodata.sim import LocoEnv

    env = LocoEnv(robot, terrain, episode_seconds=10.0)
    env.reset(seed=0)
    t0 = time.perf_counter()
    mujoco.mj_step(env.model, env.data, nstep=4 * steps)
    return 1e6 * (time.perf_counter() - t0) / steps


def _code_hash() -> str:
    """A hash of the code an episode runs (``locodata/sim``, ``locodata/experts``, robots,
    terrain specs): a change of behaviour that no parameter names still makes a new
    configuration."""
    root = Path(__file__).resolve().parent.parent / "locodata"
    files = sorted([*root.joinpath("sim").rglob("*.py"), *root.joinpath("experts").rglob("*.py"),
                    root / "robots.py", root / "format" / "terrain.py",
                    root / "format" / "models.py"])
    digest = hashlib.sha1()
    for path in files:
        digest.update(str(path.relative_to(root)).encode())
        digest.update(path.read_bytes())
    return digest.hexdigest()[:12]


def _config_key(expert: str, params: dict[str, Any], seconds: float, noise: float,
                command: float = 0.2) -> str:
    from locodata.sim.robot_model import simulator_record

    config = {"expert": expert, "params": params, "seconds": seconds, "noise": noise}
    if expert in ("stairs", "trot", "auto"):
        # the experts' full parameter sets, so a changed default is a new configuration
        # (the trot's on a stair terrain, where its stairs mode is on)
        from locodata import robots
        from locodata.experts import make_expert
        from locodata.experts.trot import stairs_mode as trot_stairs

        names = ["stairs", "trot"] if expert == "auto" else [expert]
        for name in names:
            where = "flat" if name == "stairs" else "stairs:0.1"
            described = make_expert(name, robots.get("go1"), where, **params).describe()
            config["describe" if name == expert else f"describe_{name}"] = described
        if expert == "auto":
            config["envelope"] = [trot_stairs.MIN_LEG_LENGTH, trot_stairs.MAX_STEP_PER_LEG,
                                  trot_stairs.MAX_STAIR_SLOPE, trot_stairs.MIN_TREAD,
                                  trot_stairs.SHORT_LEG_LENGTH, trot_stairs.MAX_STEP_PER_SHORT_LEG]
    if command != 0.2:
        config["command"] = command
    config["code"] = _code_hash()
    config["engine"] = simulator_record().model_dump(mode="json")  # physics differs by release
    blob = json.dumps(config, sort_keys=True)
    return hashlib.sha1(blob.encode()).hexdigest()[:10]


def _load(path: Path) -> list[dict[str, Any]]:
    if not path.exists():
        return []
    out = []
    for line in path.read_text().splitlines():
        try:
            out.append(json.loads(line))
        except json.JSONDecodeError:
            continue  # a line cut by a kill
    return out


def _resolve_robots(text: str) -> list[str]:
    from locodata import robots

    if text == "all":
        return [r.id for r in robots.list_robots() if "paper" in r.tags]
    return [r.strip() for r in text.split(",") if r.strip()]


def _cells(args) -> list[tuple[str, str]]:
    from locodata import robots
    from locodata.sim.terrains import max_step_height

    out = []
    for robot in _resolve_robots(args.robots):
        limit = max_step_height(robots.get(robot))
        for h in [float(v) for v in args.heights.split(",") if v]:
            if h <= limit:
                out.append((robot, f"stairs:{h:g}"))
        for deg in [v for v in args.slopes.split(",") if v]:
            out.append((robot, f"slope:{deg}"))
            out.append((robot, f"rough-slope:{deg}"))
    return out


def main(argv: list[str] | None = None) -> dict[str, Any]:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--robots", default="go1,aliengo,stoch3,b2", help="ids or 'all'")
    ap.add_argument("--heights", default="0.13,0.17")
    ap.add_argument("--slopes", default="", help="e.g. 25,30,40 (smooth and rough)")
    ap.add_argument("--seeds", type=int, default=20)
    ap.add_argument("--seed0", type=int, default=0)
    ap.add_argument("--seconds", type=float, default=120.0)
    ap.add_argument("--expert", default="auto",
                    help="auto (the trot's stairs mode inside its envelope, else the crawl),"
                         " stairs (the crawl) or trot")
    ap.add_argument("--params", default="{}",
                    help="JSON overrides of the expert's options (not with auto)")
    ap.add_argument("--noise", type=float, default=0.0, help="DART action noise std")
    ap.add_argument("--command", type=float, default=0.3,
                    help="forward command vx (the trot follows it; the crawl ignores it)")
    ap.add_argument("--baseline", default="trot", help="baseline expert ('' for none)")
    ap.add_argument("--baseline-seeds", type=int, default=4)
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--jsonl", type=Path, default=DEFAULT_JSONL)
    ap.add_argument("--fresh", action="store_true", help="ignore earlier results in --jsonl")
    args = ap.parse_args(argv)
    params = json.loads(args.params)
    if args.expert == "auto" and params:
        ap.error("--params needs a concrete --expert (stairs or trot), not auto")
    key = _config_key(args.expert, params, args.seconds, args.noise, args.command)
    base_params = BASELINE_PARAMS.get(args.baseline, {})
    base_key = _config_key(args.baseline, base_params, args.seconds, args.noise, args.command)
    cells = _cells(args)
    tasks = [(r, t, args.seed0 + i, args.expert, args.seconds, params, args.noise, key,
              args.command) for r, t in cells for i in range(args.seeds)]
    if args.baseline:
        tasks += [(r, t, args.seed0 + i, args.baseline, args.seconds, base_params, args.noise,
                   base_key,
                   args.command)
                  for r, t in cells for i in range(args.baseline_seeds)]
    args.jsonl.parent.mkdir(parents=True, exist_ok=True)
    if args.fresh and args.jsonl.exists():
        args.jsonl.unlink()
    done = {(d["key"], d["robot"], d["terrain"], d["seed"]): d for d in _load(args.jsonl)
            if "key" in d}
    todo = [t for t in tasks if (t[7], t[0], t[1], t[2]) not in done]
    print(f"{len(tasks)} episodes, {len(tasks) - len(todo)} already in {args.jsonl}",
          file=sys.stderr)
    started = time.perf_counter()
    with args.jsonl.open("a") as sink:
        if args.workers > 1 and len(todo) > 1:
            pool = mp.get_context("fork").Pool(args.workers)
            results = pool.imap_unordered(_run, todo, chunksize=1)
        else:
            pool, results = None, map(_run, todo)
        try:
            for n, rec in enumerate(results, 1):
                sink.write(json.dumps(rec) + "\n")
                sink.flush()
                done[(rec["key"], rec["robot"], rec["terrain"], rec["seed"])] = rec
                print(f"[{n}/{len(todo)} {time.perf_counter() - started:.0f}s] {rec['expert']} "
                      f"{rec['robot']} {rec['terrain']} seed {rec['seed']}: "
                      f"{'ok' if rec['success'] else rec['termination']}"
                      f" t={rec.get('sim_time')} vx={rec.get('mean_vx')}", file=sys.stderr)
        finally:
            if pool is not None:
                pool.terminate()
                pool.join()
    return summarize(args, cells, done, key, base_key)


def summarize(args, cells, done, key, base_key) -> dict[str, Any]:
    """Print the success table and return the final JSON summary."""
    seeds = range(args.seed0, args.seed0 + args.seeds)
    table: dict[str, dict[str, Any]] = {}
    by_reason: dict[str, int] = defaultdict(int)
    cost = []
    for robot, terrain in cells:
        recs = [done[(key, robot, terrain, s)] for s in seeds if (key, robot, terrain, s) in done]
        ok = [r for r in recs if r["success"]]
        for r in recs:
            if not r["success"]:
                by_reason[r["termination"]] += 1
            if "expert_us" in r:
                cost.append(r["expert_us"])
        cell = {"success": len(ok), "episodes": len(recs),
                "expert": ",".join(sorted({r.get("expert_used", r["expert"]) for r in recs})),
                "mean_vx": round(sum(r["mean_vx"] for r in ok) / len(ok), 4) if ok else None,
                "mean_time": round(sum(r["sim_time"] for r in ok) / len(ok), 1) if ok else None}
        if args.baseline:
            base = [done[(base_key, robot, terrain, s)]
                    for s in range(args.seed0, args.seed0 + args.baseline_seeds)
                    if (base_key, robot, terrain, s) in done]
            cell["baseline_success"] = sum(r["success"] for r in base)
            cell["baseline_episodes"] = len(base)
        table[f"{robot} {terrain}"] = cell
    print(f"\n| robot | terrain | expert | success | mean vx (m/s) | time to top (s) |"
          f"{' ' + args.baseline + ' |' if args.baseline else ''}", file=sys.stderr)
    print("|---|---|---|---|---|---|" + ("---|" if args.baseline else ""), file=sys.stderr)
    for name, c in table.items():
        robot, terrain = name.split(" ")
        extra = (f" {c['baseline_success']}/{c['baseline_episodes']} |"
                 if "baseline_success" in c else (" |" if args.baseline else ""))
        print(f"| {robot} | {terrain} | {c['expert']} | {c['success']}/{c['episodes']} |"
              f" {c['mean_vx']} |"
              f" {c['mean_time']} |{extra}", file=sys.stderr)
    physics = physics_cost(cells[0][0], cells[0][1]) if cells else 0.0
    expert_us = round(sum(cost) / len(cost), 1) if cost else None
    total_ok = sum(c["success"] for c in table.values())
    total = sum(c["episodes"] for c in table.values())
    base_ok = sum(c.get("baseline_success", 0) for c in table.values())
    base_n = sum(c.get("baseline_episodes", 0) for c in table.values())
    summary = {
        "expert": args.expert, "config": key, "cells": table,
        "success_rate": round(total_ok / total, 4) if total else None,
        "baseline": args.baseline or None,
        "baseline_success_rate": round(base_ok / base_n, 4) if base_n else None,
        "failures": dict(by_reason),
        "expert_us_per_call": expert_us,
        "physics_us_per_control_step": round(physics, 1),
        "expert_to_physics_ratio": round(expert_us / physics, 2) if expert_us and physics else None,
    }
    print(json.dumps(summary))
    return summary


if __name__ == "__main__":
    main()
