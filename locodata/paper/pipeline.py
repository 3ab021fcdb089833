"""The paper's experiment end to end: collect → compose → train → eval, for ``demo`` and
``reproduce``.

Every stage is restartable: pools are collected with ``resume`` (an interrupted collection
completes, a finished one is reused), a finished training run (``report.json``) is reused and an
interrupted one resumed, a finished evaluation (``results.json``) is reused. The stage functions
take a :class:`Reporter` that the CLI turns into progress bars.

Example:
    >>> from locodata.paper.pipeline import SCALES, run_setting
    >>> out = run_setting(3, SCALES["demo"], "demo-out")                # doctest: +SKIP
"""

from __future__ import annotations

import contextlib
import json
import os
import time
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path
from typing import Any

from locodata.compose.composer import compose
from locodata.compose.settings import SettingSpec, resolve_setting
from locodata.dataset.opener import open_dataset
from locodata.errors import LocoDataError, MissingExtraError, SelectionError
from locodata.eval.results import RESULTS_JSON, EvalResults
from locodata.format.files import MANIFEST_NAME, sha256_file
from locodata.format.layouts import get_layout
from locodata.paper.report import command_text, noise_text
from locodata.paper.stage_keys import check_stage, data_fingerprint, stage_key, write_stage
from locodata.sim.robot_model import simulator_record

SettingLike = str | SettingSpec | dict


class ExperimentError(LocoDataError):
    """A demo or reproduce run that cannot go on (a one-line reason)."""


@dataclass(frozen=True)
class Scale:
    """How much data, training and evaluation one run of the pipeline uses."""

    name: str
    flat_episodes: int
    flat_seconds: float
    stair_episodes: int  # per robot and stair height
    stair_seconds: float
    train_steps: int
    train_batch: int
    warmup: int
    window: int = 100
    model: dict[str, Any] = field(default_factory=dict)
    # the previous actions in the observation come from the applied (noisy) action; why:
    # docs/research/2026-12-22-findings.md#mixed-flat--stair-data-what-makes-a-policy-walk
    layout: str = "groq57_applied"
    stair_heights: tuple[float, ...] = (0.13, 0.17)
    noise: float = 0.2
    # None: each stair cell's expert default (the crawl 0.02, the trot's stairs mode 0.05);
    # neither tolerates the flat pool's 0.2 on every robot
    stair_noise: float | None = None
    flat_command_vx: float | str = 1.0  # or "LO:HI", drawn per episode
    # the stair crawl ignores the command (it gets and records its 0.05 m/s) and the trot's
    # stairs mode follows it (0.1–0.5 m/s); 0.3 m/s is where the trot climbs best
    # (docs/research/2026-12-22-findings.md#the-pipelines-stair-command-before-03-ms)
    stair_command_vx: float = 0.3
    command_from_data: bool = True
    eval_robots: str = "go1,stoch5,b1,b2,aliengo,stoch3"
    eval_terrains: str = "stairs:0.13,stairs:0.17,stairs:0.21,stairs:0.25,stairs:0.29,flat"
    eval_episodes: int = 1
    eval_batch: int = 8


#: ``demo``: minutes on a laptop; ``small``: about two hours on a 2-core CPU for settings 1-5;
#: ``paper``: the paper's batch and model on enough data for a GPU box.
SCALES: dict[str, Scale] = {
    # a speed range, so the policy learns to follow the command (one speed leaves it constant in
    # the data: the policy ignores it)
    "demo": Scale("demo", flat_episodes=6, flat_seconds=20.0, flat_command_vx="0.8:1.2",
                  stair_episodes=4,
                  stair_seconds=120.0, train_steps=100, train_batch=64, warmup=10,
                  model={"emb_dim": 32, "gru_hidden": 32, "mlp_hidden": 128}, window=50,
                  stair_heights=(0.13,),
                  eval_robots="go1,stoch3,aliengo,b1,a1",
                  eval_terrains="flat,slope:25,stairs:0.13", eval_batch=4),
    "small": Scale("small", flat_episodes=8, flat_seconds=60.0, flat_command_vx="0.8:1.2",
                   stair_episodes=4,
                   stair_seconds=120.0, train_steps=150, train_batch=64, warmup=15,
                   model={"emb_dim": 32, "gru_hidden": 32, "mlp_hidden": 128}, window=50),
    "paper": Scale("paper", flat_episodes=100, flat_seconds=60.0, stair_episodes=50,
                   stair_seconds=120.0, train_steps=2000, train_batch=400, warmup=50,
                   eval_terrains="stairs:0.13,stairs:0.17,stairs:0.21,stairs:0.25,stairs:0.29,"
                                 "slope:25,slope:30,slope:40,rough-slope:25,rough-slope:30,"
                                 "rough-slope:40,flat",
                   eval_episodes=3, eval_batch=16),
}


#: The demo's setting: flat walking from Go1 and Stoch3; Aliengo, B1 and A1 are unseen. Stairs
#: are evaluated zero-shot (no student of the built-in stair experts climbs yet:
#: docs/results.md).
DEMO_SETTING = SettingSpec(name="demo", description="flat from Go1 and Stoch3",
                           flat=["go1", "stoch3"], stair=[])


class Reporter:
    """Progress hooks; the default prints one plain line per stage and per milestone."""

    def stage(self, name: str, detail: str = "", total: int | None = None) -> None:
        """A new stage starts (``total``: its episodes or epochs, where known)."""
        print(f"== {name}" + (f": {detail}" if detail else ""), flush=True)

    def info(self, message: str) -> None:
        print(message, flush=True)

    def collect_progress(self, summary: Any, result: Any) -> None:
        done = summary.skipped + summary.episodes
        if summary.episodes % 5 == 0 or done == summary.total:
            print(f"  collect {done}/{summary.total} episodes, success"
                  f" {summary.successes}/{summary.episodes}", flush=True)

    def train_progress(self, metrics: dict[str, Any]) -> None:
        if metrics["epoch"] % 10 == 0:
            print(f"  train epoch {metrics['epoch']}: loss {metrics['loss']:+.4f}", flush=True)

    def eval_progress(self, done: int, total: int, job: Any) -> None:
        print(f"  eval {done}/{total} episodes", flush=True)

    def close(self) -> None:
        """Called when the pipeline ends (bars are closed)."""


@dataclass
class StageTimes:
    """Wall seconds per stage (what docs/results.md reports as the cost)."""

    collect: float = 0.0
    compose: float = 0.0
    train: float = 0.0
    eval: float = 0.0

    @property
    def total(self) -> float:
        return self.collect + self.compose + self.train + self.eval


# ---------------------------------------------------------------------------- collect
def needed_cells(settings: list[SettingLike]) -> dict[str, list[str]]:
    """Robots needing flat and stair data over the given settings (sorted, unique)."""
    flat: set[str] = set()
    stair: set[str] = set()
    for s in settings:
        spec = resolve_setting(s)
        flat.update(spec.flat)
        stair.update(spec.stair)
    return {"flat": sorted(flat), "stair": sorted(stair)}


def collect_pools(root: Path, cells: dict[str, list[str]], scale: Scale, *, workers: int,
                  seed: int, reporter: Reporter) -> list[Path]:
    """Collect (or complete) the flat pool and the stair pool under ``root``."""
    from locodata.collect.collection import collect  # noqa: PLC0415 - the sim extra (mujoco)
    from locodata.collect.config import ResumeMismatchError  # noqa: PLC0415

    pools = []
    stair_noise = scale.stair_noise
    jobs = [("flat", cells["flat"], "flat", scale.flat_episodes, scale.flat_seconds, scale.noise,
             scale.flat_command_vx),
            ("stairs", cells["stair"], ",".join(f"stairs:{h:g}" for h in scale.stair_heights),
             scale.stair_episodes, scale.stair_seconds, stair_noise, scale.stair_command_vx)]
    for name, robots, terrains, episodes, seconds, noise, vx in jobs:
        if not robots:
            continue
        path = root / f"pool-{name}"
        resume = (path / MANIFEST_NAME).exists()
        reporter.stage(f"collect {name}", f"{','.join(robots)} on {terrains}, {episodes}"
                       f" episode(s) each, ≤{seconds:g} s, command {command_text(vx)} m/s,"
                       f" DART noise {noise_text(noise)}"
                       + (" (resuming)" if resume else ""),
                       total=len(robots) * len(terrains.split(",")) * episodes)
        try:
            summary = collect(path, ",".join(robots), terrains, episodes=episodes,
                              seconds=seconds, workers=workers, seed=seed, resume=resume,
                              noise=noise, command_vx=vx, progress=reporter.collect_progress)
        except ResumeMismatchError as exc:
            raise ExperimentError(
                f"{path}: holds a pool collected with other settings"
                f" ({', '.join(exc.differences)}) than this run; use another --out, or delete"
                " that folder (locodata demo: --fresh)") from exc
        if not summary.episodes:
            reporter.info(f"  already collected: {summary.skipped} episode(s) in {path}")
        for row in summary.rows():
            reporter.info(f"  {row['robot']:>8} {row['terrain']:<12} success"
                          f" {row['success_rate']:.0%} of {row['episodes']}, vx {row['mean_vx']}")
        pools.append(path)
    return pools


# ---------------------------------------------------------------------------- compose
def _stair_heights_by_robot(pools: list[Path], robots: list[str]) -> dict[str, set[float]]:
    """The stair heights at which each of ``robots`` has a successful episode in the pools."""


    have: dict[str, set[float]] = {r: set() for r in robots}
    for p in pools:
        ep = open_dataset(p).episodes
        for rid, skill, ok, params in zip(ep["robot_id"].to_pylist(), ep["skill"].to_pylist(),
                                          ep["success"].to_pylist(),
                                          ep["terrain_params"].to_pylist(), strict=True):
            if rid in have and skill == "stair" and ok:
                have[rid].add(round(float(json.loads(params)["step_height"]), 4))
    return have


def compose_setting(setting: SettingLike, pools: list[Path], root: Path, scale: Scale, *,
                    seed: int, reporter: Reporter) -> tuple[Path, str]:
    """Compose the setting from the pools; falls back to the stair heights that have data.

    Returns the composed folder and a note (empty, or what had to change).
    """

    spec = resolve_setting(setting)
    out = root / f"setting-{spec.name}"
    heights = list(scale.stair_heights)
    reporter.stage(f"compose setting {spec.name}", spec.summary())
    try:
        ds = compose(spec, [str(p) for p in pools], out, seed=seed, stair_heights=heights,
                     overwrite=True)
        note = ""
    except SelectionError:
        have = _stair_heights_by_robot(pools, spec.stair)
        common = set.intersection(*have.values()) if have else set()
        usable = sorted(common & set(heights)) or sorted(common)
        if not usable or usable == heights:
            raise
        lacking = "; ".join(
            f"{', '.join(f'{h:g}' for h in sorted(set(heights) - hs))} m for {rid}"
            for rid, hs in have.items() if set(heights) - hs)
        note = (f"stairs at {', '.join(f'{h:g}' for h in usable)} m only (the stair expert"
                f" produced no successful episode at {lacking})")
        reporter.info(f"  {note}")
        ds = compose(spec, [str(p) for p in pools], out, seed=seed, stair_heights=usable,
                     overwrite=True)
    reporter.info(f"  {ds.num_episodes} episodes ({ds.num_frames} frames),"
                  f" {ds.manifest.provenance.parameters['episodes_per_group']} per robot × skill")
    return out, note


# ------------------------------------------------------------------------------ train
def training_layout(scale: Scale, ds: Any) -> tuple[str, str]:
    """The layout to train ``ds`` with, and a note where it differs from ``scale.layout``.

    A dataset recorded without ``action_applied`` (no DART noise, or not from ``collect``)
    trains on ``groq57``: its applied actions are its labels.
    """

    missing = [f for f in get_layout(scale.layout).features if f not in ds.features]
    if missing == ["action_applied"]:
        return "groq57", (f"layout groq57 instead of {scale.layout}: the data has no"
                          " action_applied")
    return scale.layout, ""


def stage_config(cfg: Any) -> dict[str, Any]:
    """The training options a finished run is reused for (``run-K/stage.json``).

    Paths, threads and logging intervals do not change what is computed; neither do the
    schedule fields under the constant rate, nor the window fields under episode sampling (so
    runs made before those options existed keep their key)."""
    config = {k: v for k, v in asdict(cfg).items()
              if k not in ("data", "out", "threads", "save_every", "log_every")}
    if config.get("lr_schedule") == "constant":
        del config["lr_schedule"], config["lr_final"]
    if config.get("sampling") == "episodes":
        del config["sampling"], config["burn_in"]
    if config.get("oversample_level_changes") == 1.0:
        del config["oversample_level_changes"]
    return config


def train_setting(setting: str, data: Path, root: Path, scale: Scale, *, seed: int,
                  reporter: Reporter, threads: int | None = None) -> Path:
    """Train (or resume, or reuse) the policy of one setting."""
    from locodata.bc.training.config import TrainConfig  # noqa: PLC0415
    from locodata.bc.training.trainer import train  # noqa: PLC0415

    run = root / f"run-{setting}"
    # the loader draws with replacement when B exceeds the episodes: cap B at the data size
    ds = open_dataset(str(data))
    batch = min(scale.train_batch, ds.num_episodes)
    layout, note = training_layout(scale, ds)
    cfg = TrainConfig(data=str(data), out=str(run), steps=scale.train_steps, batch=batch,
                      warmup=scale.warmup, window=scale.window, layout=layout,
                      model=dict(scale.model), seed=seed, threads=threads,
                      save_every=max(1, scale.train_steps // 4),
                      log_every=max(1, min(10, scale.train_steps // 4)))
    inputs = {"stage": "train", "data": data_fingerprint(data), "config": stage_config(cfg)}
    key = stage_key(**inputs)
    check_stage(run, key, f"a training run of setting {setting}")
    if (run / "report.json").exists():
        reporter.stage(f"train setting {setting}", f"reusing the finished run {run}")
        return run
    resume = (run / "trainer.json").exists()
    if note:
        reporter.info(f"  {note}")
    write_stage(run, key, inputs)
    reporter.stage(f"train setting {setting}", f"{scale.train_steps} epochs of {batch}"
                   f" episodes, layout {layout}" + (" (resuming)" if resume else ""),
                   total=scale.train_steps)
    rep = train(cfg, resume=resume, progress=reporter.train_progress)
    reporter.info(f"  loss {rep.loss_first:+.4f} → {rep.loss_last:+.4f},"
                  f" {rep.frames_per_s:,.0f} frames/s, {rep.seconds:.0f} s")
    return run


# ------------------------------------------------------------------------------- eval
def eval_setting(setting: str, run: Path, data: Path, root: Path, scale: Scale, *,
                 workers: int, seed: int, reporter: Reporter, plots: bool = True):
    """Evaluate one setting's policy (reusing a finished evaluation) and write its plots."""
    from locodata.eval.evaluate import evaluate  # noqa: PLC0415 - the sim extra (mujoco)

    out = root / f"eval-{setting}"
    inputs = {"stage": "eval", "weights": sha256_file(run / "model.safetensors"),
              "data": data_fingerprint(data), "seed": seed,
              "simulator": simulator_record().model_dump(mode="json"),
              "protocol": {k: getattr(scale, k) for k in (
                  "eval_robots", "eval_terrains", "eval_episodes", "eval_batch",
                  "command_from_data")}}
    key = stage_key(**inputs)
    check_stage(out, key, f"an evaluation of setting {setting}")
    if (out / RESULTS_JSON).exists():
        reporter.stage(f"eval setting {setting}", f"reusing {out}")
        return EvalResults.load(out), out
    write_stage(out, key, inputs)
    reporter.stage(f"eval setting {setting}", f"{scale.eval_robots} on {scale.eval_terrains},"
                   f" {scale.eval_episodes} episode(s) per cell")
    res = evaluate(run, scale.eval_robots, scale.eval_terrains, episodes=scale.eval_episodes,
                   seed=seed, workers=workers, batch=scale.eval_batch, setting_from=data,
                   command_from_data=scale.command_from_data,
                   progress=reporter.eval_progress)
    res.save(out)
    if plots:

        try:
            from locodata.eval.plots import write_plots  # noqa: PLC0415

            write_plots(res, out / "plots")
        except MissingExtraError as exc:
            reporter.info(f"  plots skipped: {exc}")
    return res, out


@dataclass
class SettingOutcome:
    """One setting's folders, results and cost."""

    setting: str
    data: Path | None = None
    run: Path | None = None
    eval_dir: Path | None = None
    results: Any = None
    note: str = ""
    error: str = ""
    times: StageTimes = field(default_factory=StageTimes)

    def to_dict(self) -> dict[str, Any]:
        return {"setting": self.setting, "data": str(self.data), "run": str(self.run),
                "eval": str(self.eval_dir), "note": self.note, "error": self.error,
                "times": asdict(self.times)}


def run_pipeline(settings: list[SettingLike], scale: Scale, out: str | os.PathLike, *,
                 workers: int = 2, seed: int = 0, reporter: Reporter | None = None,
                 plots: bool = True, threads: int | None = 1,
                 on_setting: Any = None) -> tuple[list[SettingOutcome], StageTimes]:
    """Collect once for all settings, then compose, train and evaluate each.

    A setting whose data cannot be composed is reported (``error``) and skipped; the others
    still run. ``on_setting(outcomes so far, shared times)`` is called after each setting (the
    CLI rewrites its report then). Returns the outcomes and the shared collection cost.
    """
    reporter = reporter or Reporter()
    root = Path(out)
    root.mkdir(parents=True, exist_ok=True)
    clock = _Timings(root / TIMINGS_NAME)
    shared = StageTimes()
    with clock.measure("collect"):
        pools = collect_pools(root, needed_cells(settings), scale, workers=workers, seed=seed,
                              reporter=reporter)
    shared.collect = clock["collect"]
    outcomes = []
    for setting in settings:
        s = resolve_setting(setting).name
        o = SettingOutcome(setting=s)
        outcomes.append(o)
        try:
            with clock.measure(f"compose:{s}"):
                o.data, o.note = compose_setting(setting, pools, root, scale, seed=seed,
                                                 reporter=reporter)
        except LocoDataError as exc:
            o.error = " ".join(str(exc).split())
            reporter.info(f"  setting {s} skipped: {o.error}")
            if on_setting is not None:
                on_setting(outcomes, shared)
            continue
        with clock.measure(f"train:{s}"):
            o.run = train_setting(s, o.data, root, scale, seed=seed, reporter=reporter,
                                  threads=threads)
        with clock.measure(f"eval:{s}"):
            o.results, o.eval_dir = eval_setting(s, o.run, o.data, root, scale,
                                                 workers=workers, seed=seed, reporter=reporter,
                                                 plots=plots)
        o.times = StageTimes(compose=clock[f"compose:{s}"], train=clock[f"train:{s}"],
                             eval=clock[f"eval:{s}"])
        if on_setting is not None:
            on_setting(outcomes, shared)
    reporter.close()
    return outcomes, shared


TIMINGS_NAME = "timings.json"


class _Timings:
    """Wall seconds per stage, summed over every (interrupted and resumed) invocation.

    A stage that is reused adds only the time it took to notice that, so the stored totals
    are the real cost of producing each stage's output.
    """

    def __init__(self, path: Path) -> None:

        self.path = path
        self.seconds: dict[str, float] = {}
        if path.exists():
            try:
                self.seconds = {k: float(v) for k, v in json.loads(path.read_text()).items()}
            except ValueError:
                self.seconds = {}

    def __getitem__(self, key: str) -> float:
        return self.seconds.get(key, 0.0)

    @contextlib.contextmanager
    def measure(self, key: str):

        t = time.perf_counter()
        try:
            yield
        finally:
            self.seconds[key] = self[key] + time.perf_counter() - t
            self.path.write_text(json.dumps(self.seconds, indent=2) + "\n")


def parse_settings(text: str) -> list[str]:
    """``1-5`` / ``1,3,5`` / ``3`` -> ``["1", ...]`` (each must be a preset)."""
    out: list[str] = []
    for part in (p.strip() for p in str(text).split(",") if p.strip()):
        lo, sep, hi = part.partition("-")
        if sep:
            if not (lo.isdigit() and hi.isdigit()) or int(lo) > int(hi):
                raise SelectionError(f"bad settings '{text}': use e.g. 1-5 or 1,3")
            out.extend(str(i) for i in range(int(lo), int(hi) + 1))
        else:
            out.append(part)
    for s in out:
        resolve_setting(s)  # raises naming the bad one
    if not out:
        raise SelectionError("no settings given")
    return list(dict.fromkeys(out))


def scale_named(name: str, **overrides: Any) -> Scale:
    """A preset scale, optionally with fields replaced."""
    if name not in SCALES:
        raise SelectionError(f"unknown scale '{name}' (known: {', '.join(SCALES)})")
    return replace(SCALES[name], **{k: v for k, v in overrides.items() if v is not None})
