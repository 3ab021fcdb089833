"""DAgger rounds: train a student, let it drive while the expert labels, aggregate, train again.

:func:`dagger` runs the whole loop from one expert pool. Round 0 trains a student on the pool;
round ``k`` collects ``episodes`` student-in-the-loop episodes per robot × terrain with the
previous round's student (the expert's action applied with probability ``betas[k-1]`` per step,
:mod:`locodata.collect.runner`), composes the pool and every round's episodes into one view
(failed episodes included: corrective rounds are mostly falls) and trains the next student on it
with the same training options. Every stage is resumable and keyed like ``locodata reproduce``:
a rerun reuses the finished stages, continues an interrupted one, and refuses a folder made
from other inputs.

Layout of ``out``::

    round-0/run/                the student trained on the expert pool
    round-1/pool/               its student-in-the-loop episodes (β = betas[0])
    round-1/data/               a view of the expert pool + round 1
    round-1/run/                the student trained on it
    ...

Example:
    >>> plan = DaggerPlan(rounds=2, betas=(0.5, 0.25), episodes=16)       # doctest: +SKIP
    >>> result = dagger("runs/dagger", "pool/", plan,
    ...                 TrainConfig(data="", out="", steps=800, layout="groq57_applied"))
    >>> result.runs[-1]                                                   # doctest: +SKIP
    PosixPath('runs/dagger/round-2/run')
"""

from __future__ import annotations

import dataclasses
import os
import shutil
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from locodata.collect.collection import collect
from locodata.collect.config import CollectConfig
from locodata.compose.composer import compose
from locodata.dataset.opener import open_dataset
from locodata.errors import LocoDataError
from locodata.format.files import MANIFEST_NAME
from locodata.paper.pipeline import stage_config
from locodata.paper.stage_keys import check_stage, data_fingerprint, stage_key, write_stage

InfoFn = Callable[[str], None]


@dataclass(frozen=True)
class DaggerPlan:
    """How many rounds, with which β each, and how many student episodes per round.

    Attributes:
        rounds: student-in-the-loop rounds after round 0.
        betas: the probability per step that the expert's action is applied, one per round
            (e.g. ``(0.5, 0.25, 0.0)``: the student drives more each round).
        episodes: student episodes per robot × terrain in each round.
        seed: the rounds' collection seeds are ``seed + k``.
    """

    rounds: int
    betas: tuple[float, ...]
    episodes: int
    seed: int = 1

    def __post_init__(self) -> None:
        if self.rounds < 1:
            raise LocoDataError(f"dagger: rounds must be at least 1, got {self.rounds}")
        if len(self.betas) != self.rounds:
            raise LocoDataError(f"dagger: {self.rounds} round(s) need {self.rounds} beta(s),"
                                f" got {list(self.betas)}")
        if any(not 0.0 <= b <= 1.0 for b in self.betas):
            raise LocoDataError(f"dagger: every beta must be in [0, 1], got {list(self.betas)}")
        if self.episodes < 1:
            raise LocoDataError(f"dagger: episodes must be at least 1, got {self.episodes}")


@dataclass
class DaggerResult:
    """What the loop made: one training run per round (round 0 first) and each round's data."""

    out: Path
    runs: list[Path] = field(default_factory=list)
    pools: list[Path] = field(default_factory=list)
    data: list[Path] = field(default_factory=list)


def dagger(out: str | os.PathLike, pool: str | os.PathLike, plan: DaggerPlan, train: Any, *,
           workers: int = 1, info: InfoFn | None = None) -> DaggerResult:
    """Run (or continue) DAgger rounds from an expert pool written by ``locodata collect``.

    Args:
        out: the loop's folder (see the module docstring).
        pool: the expert pool; its stored collection config (robots, terrains, expert, noise,
            command, height scan) is reused for every round, with the round's student and β.
        plan: rounds, betas and episodes.
        train: a :class:`~locodata.bc.training.config.TrainConfig` whose options every round
            trains with (its ``data`` and ``out`` are replaced per round).
        workers: collection worker processes.
        info: called with one line per stage (default: print).
    """
    from locodata.bc.training.trainer import train as run_train  # noqa: PLC0415 - the bc extra

    say = info or (lambda line: print(line, flush=True))
    root, pool = Path(out), Path(pool)
    if not (pool / MANIFEST_NAME).exists():
        raise LocoDataError(f"dagger: {pool} is not a dataset")
    expert = CollectConfig.resumed_from(pool)
    if expert.student is not None:
        raise LocoDataError(f"dagger: {pool} was collected with a student; start from an expert"
                            " pool")
    result = DaggerResult(out=root)
    data = pool
    for k in range(plan.rounds + 1):
        folder = root / f"round-{k}"
        if k > 0:
            student = result.runs[-1]
            cfg = expert.rebuilt(episodes=plan.episodes, seed=plan.seed + k, student=student,
                                 beta=plan.betas[k - 1], successful_only=False)
            round_pool = folder / "pool"
            say(f"== round {k}: {plan.episodes} episode(s) per cell with {student} driving"
                f" (beta {plan.betas[k - 1]:g})")
            collect(round_pool, cfg, workers=workers,
                    resume=(round_pool / MANIFEST_NAME).exists())
            result.pools.append(round_pool)
            data = folder / "data"
            staged = folder / "data.next"
            _aggregate(staged, [pool, *result.pools], f"dagger-round-{k}")
            # the round's run must have been made from this union before the old one goes
            check_stage(folder / "run", _run_key(staged, train, k), f"round {k}'s training run")
            if data.exists():
                shutil.rmtree(data)
            staged.rename(data)
            result.data.append(data)
        run = folder / "run"
        _train_round(run, data, train, run_train, say, k)
        result.runs.append(run)
    return result


def _aggregate(out: Path, sources: list[Path], name: str) -> None:
    """A view of every episode of ``sources`` (failed ones included, no balancing), in their
    robot × skill cells (each robot keeps its role: the data it contributes, whoever drove)."""
    skills: dict[str, set[str]] = {}
    for row in open_dataset(str(sources[0])).episode_rows():
        skills.setdefault(row["skill"], set()).add(row["robot_id"])
    other = sorted(set(skills) - {"flat", "stair"})
    if other:
        raise LocoDataError(f"dagger: the pool holds {', '.join(other)} episodes; rounds are"
                            " aggregated by flat and stair skill only (collect a flat or stair"
                            " pool)")
    spec = {"name": name, "flat": sorted(skills.get("flat", set())),
            "stair": sorted(skills.get("stair", set()))}
    compose(spec, [str(s) for s in sources], out, include_failed=True, overwrite=True,
            name=name, balance=False)


def _run_key(data: Path, template: Any, k: int) -> str:
    cfg = dataclasses.replace(template, data=str(data), out="")
    return stage_key(stage="dagger-train", round=k, data=data_fingerprint(data),
                     config=stage_config(cfg))


def _train_round(run: Path, data: Path, template: Any, run_train: Any, say: InfoFn,
                 k: int) -> None:
    from locodata.bc import checkpoint as ck  # noqa: PLC0415 - the bc extra

    cfg = dataclasses.replace(template, data=str(data), out=str(run))
    key = _run_key(data, template, k)
    check_stage(run, key, f"round {k}'s training run")
    if (run / ck.REPORT_NAME).exists():
        say(f"== round {k}: {run} is trained (reused)")
        return
    resume = (run / ck.TRAINER_NAME).exists()
    write_stage(run, key, {"round": k, "data": str(data), "config": stage_config(cfg)})
    say(f"== round {k}: training {run} on {data}" + (" (resumed)" if resume else ""))
    run_train(cfg, resume=resume)
