"""Closed-loop evaluation of a trained policy (or the built-in experts) on robots × terrains.

The paper's protocol: every robot is run in :class:`~locodata.sim.env.LocoEnv` on every terrain
with a forward command of 1 m/s (``command_vx``), or, with ``command_from_data``, at the median
command the training data of that terrain's skill was collected with (stairs → the ``stair``
episodes, flat and slopes → the ``flat`` ones). Success is the env's: stairs = every foot on
the top landing (all 8 steps climbed), slopes = every foot past the ramp, flat = no fall for
the episode and the mean forward speed within 25 % of the command. Each cell gets a time limit
that fits its pace (:func:`default_seconds`) unless ``seconds`` is given: the command, or the
slower speed the expert actually achieved on that skill when the data is known (the built-in
stair crawl ignores its command). Episodes are seeded; K per cell give a success rate.

Each robot is labelled with its role (ZS/FO/SO/FS, and the paper's label: FS is printed "SO")
from the composed dataset's manifest (``setting_from``), else from the run's training data.

Example:
    >>> from locodata.eval.evaluate import evaluate
    >>> res = evaluate("expert", robots="go1", terrains="flat", episodes=1,
    ...                seconds=2.0)                                      # doctest: +SKIP
    >>> print(res.to_markdown())                                        # doctest: +SKIP
"""

from __future__ import annotations

import contextlib
import json
import os
import platform
import time
import zlib
from collections.abc import Callable, Iterator, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from locodata.collect.workers import worker_pool
from locodata.compose.settings import PAPER_LABELS, paper_label
from locodata.dataset.opener import open_dataset
from locodata.dataset.reader import manifest_sha256
from locodata.errors import LocoDataError
from locodata.eval.config import PAPER_ROBOTS, PAPER_TERRAINS, EvalConfig, EvalError
from locodata.eval.results import CellResult, EvalResults
from locodata.eval.rollout import (
    EXPERT,
    EpisodeSpec,
    Job,
    JobResult,
    JobRunner,
    RolloutConfig,
    worker_init,
    worker_run,
)
from locodata.experts.registry import make_expert
from locodata.format.files import MANIFEST_NAME
from locodata.format.layouts import ROBOT_ENCODING, Layout
from locodata.format.models import RobotSpec
from locodata.format.terrain import TerrainSpec, parse_terrains
from locodata.sim.terrains import check_feasible, make_terrain

FLAT_SECONDS = 10.0
MIN_SECONDS = 10.0
MAX_SECONDS = 120.0
#: Signals a layout may read that LocoEnv provides (observation, privileged, own actions).
ENV_SIGNALS = ("joint_pos", "joint_vel", "projected_gravity", "base_ang_vel", "command",
               "base_lin_vel", "base_pos", "base_quat", "foot_contact", "foot_ground_height",
               "foot_pos", "joint_torque", "action", "height_scan")

ProgressFn = Callable[[int, int, JobResult], None]


# ------------------------------------------------------------------------------- inputs
def default_seconds(terrain: str | TerrainSpec, robot: RobotSpec, vx: float) -> float:
    """A time limit that fits the command: twice the time to cross the course, plus 2 s.

    Flat ground has no course: ``FLAT_SECONDS`` (10 s). Limits are clipped to
    [``MIN_SECONDS``, ``MAX_SECONDS``] (10 s, 120 s).
    """

    t = make_terrain(terrain if isinstance(terrain, str) else str(terrain))
    if t.goal_x is None:
        return FLAT_SECONDS
    distance = t.goal_x + robot.base_length + 0.5  # start up to one tread back, feet past goal
    limit = 2.0 * distance / max(abs(float(vx)), 0.05) + 2.0
    return float(round(min(MAX_SECONDS, max(MIN_SECONDS, limit)), 1))


def eval_seed(seed: int, robot_id: str, terrain: str, number: int) -> int:
    """The seed of one evaluation episode (a different stream from collection's seeds)."""
    ss = np.random.SeedSequence([int(seed) & 0xFFFFFFFF, zlib.crc32(b"eval"),
                                 zlib.crc32(robot_id.encode()), zlib.crc32(terrain.encode()),
                                 int(number)])
    return int(ss.generate_state(1)[0] & 0x7FFFFFFF)


def check_run(run: str | os.PathLike) -> dict[str, Any]:
    """The run's config, after checking LocoEnv can feed its layout and take its actions."""

    path = Path(run)
    cfg_path = path / "config.json"
    if not path.is_dir():
        raise EvalError(f"{path}: no such training run folder")
    if not cfg_path.exists():
        hint = " (this is a dataset, not a run)" if (path / MANIFEST_NAME).exists() else ""
        raise EvalError(f"{path}: not a locodata training run (no config.json){hint}")

    try:
        cfg = json.loads(cfg_path.read_text())
    except ValueError as exc:
        raise EvalError(f"{cfg_path}: not valid JSON ({exc})") from None
    if cfg.get("format") != "locodata-bc-run" or "layout" not in cfg:
        raise EvalError(f"{cfg_path}: not a locodata-bc-run config")
    try:
        layout = Layout.from_dict(cfg["layout"])
    except (KeyError, TypeError) as exc:
        raise EvalError(f"{cfg_path}: unreadable layout ({exc})") from None
    for term in layout.terms:
        if term.feature != ROBOT_ENCODING and term.feature not in ENV_SIGNALS:
            raise EvalError(
                f"{path}: layout '{layout.name}' reads '{term.feature}', which LocoEnv does not"
                f" provide (it provides: {', '.join(ENV_SIGNALS)})"
            )
    action_dim = int(cfg.get("model", {}).get("action_dim", -1))
    if action_dim != 12:
        raise EvalError(f"{path}: the policy outputs {action_dim} actions; LocoEnv takes 12")
    return cfg


def _open_dataset(uri: str | os.PathLike, what: str):

    try:
        return open_dataset(uri)
    except LocoDataError as exc:
        raise EvalError(f"{what} {uri}: {exc}") from None


def roles_of(ds: Any) -> dict[str, str]:
    """Roles from a composed manifest, else derived from which skills each robot has data of."""
    if ds.manifest.roles:
        return dict(ds.manifest.roles)
    skills: dict[str, set[str]] = {}
    for rid, skill in zip(ds.robot_ids.tolist(), ds.episodes["skill"].to_pylist(), strict=True):
        skills.setdefault(rid, set()).add(skill)
    out = {}
    for rid, s in skills.items():
        flat, stair = "flat" in s, "stair" in s
        out[rid] = "FS" if flat and stair else "FO" if flat else "SO" if stair else "ZS"
    return out


def _achieved_vx(ds: Any) -> np.ndarray:
    """Each episode's achieved forward speed: ``extra.mean_velocity`` (collect), else NaN."""

    out = []
    for text in ds.episodes["extra"].to_pylist():
        try:
            v = (json.loads(text) if text else {}).get("mean_velocity")
        except ValueError:
            v = None
        out.append(float(v[0]) if isinstance(v, list) and v else np.nan)
    return np.array(out, np.float64)


def commands_by_skill(ds: Any) -> dict[str, dict[str, Any]]:
    """Per skill: median commanded vx, median achieved vx (None if unknown), episodes used.

    Successful episodes are used (all of the skill's episodes if none succeeded). The achieved
    speed matters because an expert may ignore the command (the stair crawl does): time limits
    are fitted to the slower of the two.
    """
    ep = ds.episodes
    skills = ep["skill"].to_pylist()
    vx = np.array([c[0] for c in ep["command"].to_pylist()], np.float64)
    achieved = _achieved_vx(ds)
    ok = np.array(ep["success"].to_pylist(), bool)
    out = {}
    for skill in sorted(set(skills)):
        sel = np.array([s == skill for s in skills])
        use = sel & ok if (sel & ok).any() else sel
        speeds = achieved[use]
        speeds = speeds[np.isfinite(speeds)]
        out[skill] = {"command_vx": round(float(np.median(vx[use])), 4),
                      "speed": round(float(np.median(speeds)), 4) if len(speeds) else None,
                      "episodes": int(use.sum())}
    return out


def _command_for(terrain: TerrainSpec, vx_default: float,
                 by_skill: dict[str, dict[str, Any]] | None, use_data: bool
                 ) -> tuple[float, str, float]:
    """(commanded vx, where it came from, the speed the time limit is fitted to)."""
    skill = terrain.skill
    source_skill = skill if by_skill and skill in by_skill else (
        "flat" if by_skill and skill == "slope" and "flat" in by_skill else None)
    info = by_skill[source_skill] if source_skill else None
    if use_data and info is not None:
        vx = info["command_vx"]
        note = "" if source_skill == skill else f" (no {skill} data)"
        source = f"data: median of {info['episodes']} {source_skill} episodes{note}"
    else:
        vx = vx_default
        source = "--command-vx" + (f" (no {skill} data)" if use_data else "")
    pace = vx
    if info is not None and info["speed"] is not None and info["speed"] > 0:
        pace = min(abs(vx), info["speed"])
    return vx, source, pace


def _attention_terrains(terrains: list[str], choice: str | Sequence[str]) -> set[str]:
    if choice == "all":
        return set(terrains)
    if choice == "none":
        return set()
    if choice != "auto":
        named = ([str(TerrainSpec.parse(t)) for t in choice] if not isinstance(choice, str)
                 else [str(t) for t in parse_terrains(choice)])
        unknown = [t for t in named if t not in terrains]
        if unknown:
            raise EvalError(f"--attention names {', '.join(unknown)}, which is not among the"
                            f" evaluated terrains ({', '.join(terrains)})")
        return set(named)
    chosen = {t for t in terrains if t == "flat"}
    stairs = [t for t in terrains if t.startswith("stairs:")]
    if stairs:  # the paper's appendix uses the 17 cm stairs
        h = [TerrainSpec.parse(t).params["step_height"] for t in stairs]
        chosen.add(stairs[int(np.argmin(np.abs(np.array(h) - 0.17)))])
    slopes = [t for t in terrains if t.startswith("rough-slope")] or [
        t for t in terrains if t.startswith("slope")]
    if slopes:
        chosen.add(slopes[0])
    return chosen


def _check_backend(run: str | os.PathLike, backend: str, robot: RobotSpec) -> None:
    """Fail before any episode runs when the run cannot be stepped by ``backend`` (an unknown
    backend, a missing or stale export)."""
    from locodata.bc.deploy.policy import Policy  # noqa: PLC0415

    if backend == "torch":  # check_run has read the run; its weights load in the workers
        return
    try:
        Policy.load(run, backend=backend, robot=robot)
    except LocoDataError as exc:
        raise EvalError(str(exc)) from None


def machine_info() -> dict[str, Any]:
    """CPU model, core count, OS and Python of this machine (for the results' cost line)."""
    cpu = platform.processor() or platform.machine()
    with contextlib.suppress(OSError):
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                cpu = line.split(":", 1)[1].strip()
                break
    info = {"cpu": cpu, "cores": os.cpu_count(), "os": platform.platform(),
            "python": platform.python_version()}
    with contextlib.suppress(ImportError):
        import torch  # noqa: PLC0415 - torch (the bc extra)

        info["torch"] = torch.__version__
        info["gpu"] = torch.cuda.get_device_name(0) if torch.cuda.is_available() else None
    return info


# ------------------------------------------------------------------------------- planning
def plan_jobs(robots: Sequence[RobotSpec], cells: list[CellResult], episodes: int, seed: int,
              batch: int, trace_attention: set[str]) -> list[Job]:
    """Episodes grouped per robot into jobs of at most ``batch`` (longest limits first)."""
    jobs = []
    index_of = {r.id: i for i, r in enumerate(robots)}
    for robot in robots:
        specs = []
        for c in (c for c in cells if c.robot == robot.id):
            for k in range(episodes):
                specs.append(EpisodeSpec(
                    terrain=c.terrain, number=k, seed=eval_seed(seed, robot.id, c.terrain, k),
                    command=tuple(float(x) for x in c.command), seconds=c.seconds,
                    trace=k == 0, attention=k == 0 and c.terrain in trace_attention,
                ))
        specs.sort(key=lambda s: -s.seconds)
        for lo in range(0, len(specs), batch):
            jobs.append(Job(len(jobs), index_of[robot.id], tuple(specs[lo:lo + batch])))
    return jobs


def _job_results(config: RolloutConfig, jobs: list[Job],
                 workers: int) -> contextlib.AbstractContextManager[Iterator[JobResult]]:
    return worker_pool(jobs, workers=workers, run=worker_run,
                       local=lambda: JobRunner(config).run, initializer=worker_init,
                       initargs=(config, os.getpid()), ordered=False)


# ------------------------------------------------------------------------------ evaluate
def evaluate(
    policy: str | os.PathLike | EvalConfig,
    robots: str | Sequence[str | RobotSpec] = PAPER_ROBOTS,
    terrains: str | Sequence[str] = PAPER_TERRAINS,
    *,
    progress: ProgressFn | None = None,
    **options: Any,
) -> EvalResults:
    """Run a policy (a ``locodata train`` run folder) or ``"expert"`` on robots × terrains.

    Args:
        policy: an :class:`~locodata.eval.config.EvalConfig`, or the run directory (or
            ``"expert"``) with ``robots``, ``terrains`` and ``options`` (the config's other
            fields: ``episodes``, ``seed``, ``workers``, ``batch``, ``command_vx``,
            ``command_from_data``, ``setting_from``, ``seconds``, ``expert``, ``attention``,
            ``record_qpos``, ``pass_threshold``, ``backend``) to build one.
        robots: ids, ``all``, ``training``, ``random:<n>`` (string) or a list.
        terrains: ``stairs:0.13,...,slope:25,rough-slope:40,flat`` or a list.
        progress: called after every job with (episodes done, episodes total, job result).

    Raises:
        LocoDataError: a bad run, robot, terrain, dataset or argument (nothing is run).
    """
    started = time.perf_counter()
    cfg = policy if isinstance(policy, EvalConfig) else EvalConfig.build(policy, robots,
                                                                         terrains, **options)
    policy, specs, names = cfg.policy, list(cfg.robots), list(cfg.terrains)
    episodes, seed, workers, batch = cfg.episodes, cfg.seed, cfg.workers, cfg.batch
    command_vx, command_from_data = cfg.command_vx, cfg.command_from_data
    setting_from, seconds, expert = cfg.setting_from, cfg.seconds, cfg.expert
    attention, record_qpos, backend = cfg.attention, cfg.record_qpos, cfg.backend
    pass_threshold = cfg.pass_threshold

    is_expert = str(policy) == EXPERT
    run_cfg = None if is_expert else check_run(policy)
    if not is_expert:
        _check_backend(policy, backend, specs[0])
    ds = None
    ds_note = ""
    if setting_from is not None:
        ds = _open_dataset(setting_from, "--setting-from")
    elif run_cfg is not None:
        uri = str(run_cfg.get("dataset", {}).get("uri", ""))
        with contextlib.suppress(LocoDataError, OSError):
            ds = _open_dataset(uri, "the run's dataset") if uri else None
        if ds is None:
            ds_note = f"the run's dataset ({uri or 'unknown'}) cannot be opened: roles unknown"
        elif run_cfg["dataset"].get("manifest_sha256") not in (None, manifest_sha256(ds)):
            if command_from_data:
                raise EvalError(f"the run's dataset {uri} changed since the run was trained"
                                " (its manifest differs), so the commands derived from it would"
                                " not be the run's; pass --setting-from DATASET to evaluate with"
                                " the data as it is now")
            ds_note = (f"the run's dataset ({uri}) changed since the run was trained: roles"
                       " are taken from it as it is now")
    if command_from_data and ds is None:
        raise EvalError("--command-from-data needs --setting-from DATASET (or a run whose"
                        " training dataset can be opened)")
    roles = roles_of(ds) if ds is not None and not is_expert else {}
    by_skill = commands_by_skill(ds) if ds is not None else None

    cells = []
    for robot in specs:
        for name in names:
            terrain = make_terrain(name)
            check_feasible(terrain, robot)
            agent = make_expert(expert, robot, terrain) if is_expert else None
            vx, source, pace = _command_for(terrain.spec, float(command_vx), by_skill,
                                            command_from_data)
            if agent is not None and agent.followed_command(vx) != vx:
                # an expert with a command range (the trot on stairs) is given what it follows
                vx = agent.followed_command(vx)
                source += f", clamped to the {agent.name} expert's range"
                pace = min(pace, abs(vx))
            role = roles.get(robot.id, "ZS" if roles else "")
            cells.append(CellResult(
                robot=robot.id, terrain=name, role=role,
                label=paper_label(role) if role in PAPER_LABELS else role,
                command=[vx, 0.0, 0.0], command_source=source,
                seconds=float(seconds) if seconds else default_seconds(name, robot, pace),
                pass_threshold=float(pass_threshold),
            ))
    trace_attention = set() if is_expert else _attention_terrains(names, attention)
    jobs = plan_jobs(specs, cells, int(episodes), int(seed), int(batch), trace_attention)
    config = RolloutConfig(policy=EXPERT if is_expert else str(Path(policy).resolve()),
                           expert=expert, robots=tuple(specs), record_qpos=record_qpos,
                           backend=backend)

    total = sum(len(j.episodes) for j in jobs)
    results: list[JobResult] = []
    done = 0
    with _job_results(config, jobs, int(workers)) as stream:
        for res in stream:
            results.append(res)
            done += len(res.records)
            if progress is not None:
                progress(done, total, res)
    results.sort(key=lambda r: r.index)

    records = [rec for r in results for rec in r.records]
    order = {(c.robot, c.terrain): i for i, c in enumerate(cells)}
    records.sort(key=lambda e: (order[(e.robot, e.terrain)], e.episode))
    for c in cells:
        c.add([e for e in records if e.robot == c.robot and e.terrain == c.terrain])
    traces = {}
    for r in results:
        traces.update(r.traces)
    traces = dict(sorted(traces.items(), key=lambda kv: order[kv[0]]))

    manifest = ds.manifest if ds is not None else None
    config_out = {
        "policy": "expert" if is_expert else str(policy),
        "expert": expert if is_expert else None,
        "layout": None if run_cfg is None else run_cfg["layout"]["name"],
        "backend": None if is_expert else backend,
        "robots": [r.id for r in specs], "terrains": names, "episodes": int(episodes),
        "seed": int(seed), "workers": int(workers), "batch": int(batch),
        "command_vx": float(command_vx), "command_from_data": bool(command_from_data),
        "commands_by_skill": by_skill, "seconds": seconds,
        "setting_from": None if setting_from is None else str(setting_from),
        "setting": None if manifest is None else manifest.setting,
        "dataset": None if ds is None else ds.uri, "roles": roles, "note": ds_note,
        "pass_threshold": float(pass_threshold),
        "attention": attention if isinstance(attention, str) else list(attention),
        "attention_terrains": sorted(trace_attention),
        "sim_steps": int(sum(r.sim_steps for r in results)),
        "robot_specs": {r.id: r.model_dump(mode="json") for r in specs},
    }
    title = ("Built-in experts" if is_expert else f"Policy {Path(policy).name}") + (
        f", setting {manifest.setting}" if manifest is not None and manifest.setting else "")
    config_out["title"] = title
    return EvalResults(config=config_out, cells=cells, episodes=records, traces=traces,
                       machine=machine_info(), elapsed_s=time.perf_counter() - started)


__all__ = ["check_run", "commands_by_skill", "default_seconds", "eval_seed", "evaluate",
           "machine_info", "plan_jobs", "roles_of"]
