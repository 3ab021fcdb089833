"""Collection throughput: `locodata collect` (expert + env + writer) against raw `mj_step`.

Run:
    python benchmarks/collect.py                       # go1 + b2, flat, 4 × 20 s episodes each
    python benchmarks/collect.py --robots go1 --episodes 2 --seconds 5
    python benchmarks/collect.py --workers 1,2         # also the multi-process scaling
    python benchmarks/collect.py --robots go1 --episodes 1 --seconds 5 --stairs  # + stairs

What is measured, in one run:

- ``collect``: :func:`locodata.collect.collection.collect` with the trot expert, DART noise 0.2 and
  every privileged column, in-process (``workers=1``), writing a real dataset (each episode
  committed durably, compaction and stats at the end). Physics steps per second = 4 × control
  steps / time.
- ``raw``: ``mj_step(model, data, nstep=4)`` on the same models, replaying the states the
  collection recorded (trunk pose and velocity, joint positions and velocities, the applied
  targets as ctrl), so the physics does the same contacts; only the ``mj_step`` calls are timed.

With ``--stairs [TERRAIN]`` (default ``stairs:0.17``) the same two measurements are repeated on
that terrain with the stair crawl, once as shipped (``predict``: each leg step checked by MuJoCo
rollouts, whose physics is part of the expert's cost, not of the counted steps) and once with
``predict=False`` (the rule-only crawl), over ``--stairs-seconds`` episodes (default 30 s), and
with the trot's stairs mode on ``--stairs-trot-robots`` (default aliengo, stoch3, b2: the robots
``auto`` gives the trot on 13 and 17 cm stairs).

The machine is shared, so both are timed in CPU seconds of this process (``time.process_time``)
as well as wall seconds; ``ratio`` (the headline) = collect CPU steps/s ÷ raw CPU steps/s. With
``--workers 1,2`` the extra runs report wall-clock steps/s of the whole multi-process run
(CPU time of the workers is not visible from here). The last line is one JSON object with
``sim_steps_per_s``, ``raw_steps_per_s`` and ``ratio`` (flat), and with ``--stairs`` a
``stairs`` object holding the same for ``predict`` and ``rule``.
"""

from __future__ import annotations

import argparse
import json
import platform
import shutil
import sys
import tempfile
import time
from pathlib import Path

import numpy as np


def raw_replay(ds_path: Path) -> tuple[float, float, int]:
    """CPU and wall seconds of ``mj_step`` replaying every recorded frame; physics steps."""
    import mujoco

    import locodata
    from locodata.sim.robot_model import build_model

    ds = locodata.open(ds_path)
    cpu = wall = 0.0
    steps = 0
    models = {}
    for row, ep in ds.iter_episodes():
        key = (row["robot_id"], row["terrain"])
        if key not in models:
            model, info = build_model(ds.robots[row["robot_id"]], row["terrain"])
            models[key] = (model, info, mujoco.MjData(model))
        model, info, data = models[key]
        quat = ep["base_quat"].astype(np.float64)
        for t in range(len(quat)):
            data.qpos[info.root_qpos : info.root_qpos + 3] = ep["base_pos"][t]
            data.qpos[info.root_qpos + 3 : info.root_qpos + 7] = quat[t]
            data.qpos[info.qpos_adr] = ep["joint_pos"][t]
            rot = np.empty(9)
            mujoco.mju_quat2Mat(rot, quat[t] / np.linalg.norm(quat[t]))
            data.qvel[info.root_dof : info.root_dof + 3] = rot.reshape(3, 3) @ ep["base_lin_vel"][t]
            data.qvel[info.root_dof + 3 : info.root_dof + 6] = ep["base_ang_vel"][t]
            data.qvel[info.dof_adr] = ep["joint_vel"][t]
            spec = info.robot
            data.ctrl[info.actuator_ids] = (np.asarray(spec.default_joint_pos)
                                            + spec.action_scale * ep["action_applied"][t])
            c0, w0 = time.process_time(), time.perf_counter()
            mujoco.mj_step(model, data, nstep=4)
            cpu += time.process_time() - c0
            wall += time.perf_counter() - w0
            steps += 4
    return cpu, wall, steps


def run_collect(out: Path, robots: str, episodes: int, seconds: float, workers: int,
                terrain: str = "flat", expert: str = "trot", noise: float = 0.2):
    from locodata.collect.collection import collect

    if out.exists():
        shutil.rmtree(out)
    c0, w0 = time.process_time(), time.perf_counter()
    summary = collect(out, robots, terrain, episodes=episodes, seconds=seconds, expert=expert,
                      workers=workers, seed=0, noise=noise)
    return time.process_time() - c0, time.perf_counter() - w0, summary


def measure(out: Path, robots: str, episodes: int, seconds: float, terrain: str = "flat",
            expert: str = "trot", noise: float = 0.2) -> dict:
    """One in-process collection and the raw ``mj_step`` replay of what it recorded."""
    cpu, wall, summary = run_collect(out, robots, episodes, seconds, 1, terrain, expert,
                                     noise)
    steps = summary.sim_steps
    raw_cpu, raw_wall, raw_steps = raw_replay(out)
    assert raw_steps == steps, (raw_steps, steps)
    result = {
        "robots": robots, "terrain": terrain, "expert": expert, "episodes_per_robot": episodes,
        "seconds": seconds, "physics_steps": steps, "episodes": summary.episodes,
        "success": summary.successes, "falls": sum(c.falls for c in summary.cells.values()),
        "collect_cpu_s": round(cpu, 3), "collect_wall_s": round(wall, 3),
        "raw_cpu_s": round(raw_cpu, 3), "raw_wall_s": round(raw_wall, 3),
        "sim_steps_per_s": round(steps / cpu, 1),
        "raw_steps_per_s": round(raw_steps / raw_cpu, 1),
        "sim_steps_per_s_wall": round(steps / wall, 1),
        "raw_steps_per_s_wall": round(raw_steps / raw_wall, 1),
        "us_per_control_step_cpu": round(1e6 * cpu * 4 / steps, 1),
    }
    result["ratio"] = round(result["sim_steps_per_s"] / result["raw_steps_per_s"], 3)
    result["ratio_wall"] = round(result["sim_steps_per_s_wall"]
                                 / result["raw_steps_per_s_wall"], 3)
    return result


def register_rule_only_stairs() -> str:
    """Register the stair expert with ``predict=False`` under its own name (in-process)."""
    from locodata.experts import make_expert, register_expert

    def factory(robot, terrain, **options):
        return make_expert("stairs", robot, terrain, predict=False, **options)

    register_expert("stairs-rule", factory, overwrite=True)
    return "stairs-rule"


def report(label: str, r: dict) -> None:
    print(f"{label}: collect {r['sim_steps_per_s']:.0f} physics steps/s (CPU), "
          f"{r['sim_steps_per_s_wall']:.0f} (wall) over {r['physics_steps']} steps; "
          f"raw mj_step {r['raw_steps_per_s']:.0f} (CPU), {r['raw_steps_per_s_wall']:.0f} (wall);"
          f" ratio {r['ratio']:.3f} (CPU), {r['ratio_wall']:.3f} (wall); "
          f"{r['us_per_control_step_cpu']:.0f} us CPU per control step; "
          f"{r['episodes']} episodes, {r['success']} success, {r['falls']} falls")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--robots", default="go1,b2")
    parser.add_argument("--episodes", type=int, default=4, help="per robot")
    parser.add_argument("--seconds", type=float, default=20.0)
    parser.add_argument("--workers", default="1", help="comma-separated worker counts")
    parser.add_argument("--stairs", nargs="?", const="stairs:0.17", default=None,
                        metavar="TERRAIN", help="also measure the stair expert, with and "
                        "without its rollout check (default terrain stairs:0.17)")
    parser.add_argument("--stairs-seconds", type=float, default=30.0,
                        help="episode length of the stair runs")
    parser.add_argument("--stairs-trot-robots", default="aliengo,stoch3,b2",
                        help="robots for the trot's stairs mode on the stair terrain ('': none)")
    parser.add_argument("--stairs-noise", type=float, default=0.2,
                        help="DART noise of the stair collections (the crawl's default is 0.02)")
    args = parser.parse_args()
    worker_counts = [int(w) for w in args.workers.split(",")]

    tmp = Path(tempfile.mkdtemp(prefix="locodata-bench-collect-"))
    try:
        # warm-up: compile the numba kernels and import everything before timing
        first = args.robots.split(",")[0]
        run_collect(tmp / "warmup", first, 1, 0.5, 1)
        if args.stairs:
            rule = register_rule_only_stairs()
            for expert in ("stairs", rule, "trot"):
                run_collect(tmp / "warmup", first, 1, 2.0, 1, args.stairs, expert)
        result = measure(tmp / "w1", args.robots, args.episodes, args.seconds)
        scaling = {}
        for k in worker_counts:
            if k == 1:
                scaling["1"] = result["sim_steps_per_s_wall"]
                continue
            _, wall_k, summary_k = run_collect(tmp / f"w{k}", args.robots, args.episodes,
                                               args.seconds, k)
            scaling[str(k)] = round(summary_k.sim_steps / wall_k, 1)
        result["wall_steps_per_s_by_workers"] = scaling
        result["machine"] = f"{platform.machine()} {platform.processor() or ''}".strip()
        report("flat, trot", result)
        print(f"wall steps/s by workers: {scaling}")
        if args.stairs:
            stairs = {
                "terrain": args.stairs, "seconds": args.stairs_seconds,
                "noise": args.stairs_noise,
                "predict": measure(tmp / "stairs", args.robots, args.episodes,
                                   args.stairs_seconds, args.stairs, "stairs", args.stairs_noise),
                "rule": measure(tmp / "stairs-rule", args.robots, args.episodes,
                                args.stairs_seconds, args.stairs, rule, args.stairs_noise),
            }
            if args.stairs_trot_robots:
                stairs["trot"] = measure(tmp / "stairs-trot", args.stairs_trot_robots,
                                         args.episodes, args.stairs_seconds, args.stairs, "trot",
                                         args.stairs_noise)
            stairs["predict_cost_x"] = round(stairs["predict"]["us_per_control_step_cpu"]
                                             / stairs["rule"]["us_per_control_step_cpu"], 2)
            report(f"{args.stairs}, stairs (predict)", stairs["predict"])
            report(f"{args.stairs}, stairs (predict=False)", stairs["rule"])
            if args.stairs_trot_robots:
                report(f"{args.stairs}, trot stairs mode ({args.stairs_trot_robots})",
                       stairs["trot"])
            result["stairs"] = stairs
        print(json.dumps(result))
    finally:
        shutil.rmtree(tmp, ignore_errors=True)


if __name__ == "__main__":
    sys.exit(main())
