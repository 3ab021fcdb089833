"""What an evaluation runs: :class:`EvalConfig`, validated and resolved once, before anything runs.

Example:
    >>> cfg = EvalConfig.build("expert", robots="go1", terrains="flat", episodes=2)
    >>> [r.id for r in cfg.robots], cfg.terrains, cfg.episodes
    (['go1'], ('flat',), 2)
    >>> EvalConfig.build("expert", robots="go1", terrains="flat", episodes=0)
    Traceback (most recent call last):
    ...
    locodata.eval.config.EvalError: episodes must be at least 1, got 0
"""

from __future__ import annotations

import dataclasses
import json
import os
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from locodata import robots as registry
from locodata.errors import LocoDataError
from locodata.eval.results import RESULTS_JSON
from locodata.format.models import RobotSpec
from locodata.format.terrain import TerrainSpec, parse_terrains

#: The paper's terrains: 8 stairs at five heights, two ramps and flat ground.
PAPER_TERRAINS = ("stairs:0.13,stairs:0.17,stairs:0.21,stairs:0.25,stairs:0.29,"
                  "slope:25,rough-slope:40,flat")
#: The paper's evaluation robots.
PAPER_ROBOTS = "go1,stoch5,b1,b2,aliengo,stoch3"
BACKENDS = ("torch", "onnx", "numba")


class EvalError(LocoDataError):
    """An evaluation cannot run as asked (one line, nothing is run)."""


@dataclass(frozen=True)
class EvalConfig:
    """Everything an evaluation depends on, with the paper's protocol as defaults.

    Attributes:
        policy: a ``locodata train`` run folder, or ``"expert"`` for the built-in experts.
        robots: the robots, resolved (each once, in order).
        terrains: the terrain names, parsed (each once, in order).
        episodes: K episodes per robot × terrain.
        seed: the evaluation seed (episode seeds are derived per robot, terrain and episode).
        workers: worker processes (the results do not depend on it).
        batch: episodes of one robot run in lockstep per job (one batched policy step).
        command_vx: forward command (m/s) unless ``command_from_data``.
        command_from_data: command each terrain at the median speed of its skill's training
            episodes (needs ``setting_from`` or a run whose dataset can be opened).
        setting_from: a composed dataset: robots' roles, the setting, and the data speeds.
        seconds: one time limit for every cell (default: each cell's own, from its pace).
        expert: the expert for ``policy="expert"`` (``auto`` picks per robot and terrain).
        attention: terrains whose first episode gets attention weights (``auto``: flat, the
            stairs nearest 17 cm, the first rough slope), ``all``, ``none`` or a list.
        record_qpos: keep joint positions of the traced episodes (for rendered frames).
        pass_threshold: success rate at which a cell counts as ✓.
        backend: what steps the policy: ``torch``, or the exported ``onnx`` / ``numba``.
    """

    policy: str
    robots: tuple[RobotSpec, ...]
    terrains: tuple[str, ...]
    episodes: int = 1
    seed: int = 0
    workers: int = 1
    batch: int = 8
    command_vx: float = 1.0
    command_from_data: bool = False
    setting_from: str | None = None
    seconds: float | None = None
    expert: str = "auto"
    attention: str | tuple[str, ...] = "auto"
    record_qpos: bool = False
    pass_threshold: float = 0.5
    backend: str = "torch"

    @classmethod
    def build(
        cls,
        policy: str | os.PathLike,
        robots: str | Sequence[str | RobotSpec] = PAPER_ROBOTS,
        terrains: str | Sequence[str | TerrainSpec] = PAPER_TERRAINS,
        **options: Any,
    ) -> EvalConfig:
        """Resolve robot and terrain strings and check every option (one-line errors).

        ``options`` are the other fields; unknown names are an error.
        """
        unknown = set(options) - {f.name for f in dataclasses.fields(cls)}
        if unknown:
            raise EvalError(f"unknown evaluation option(s): {', '.join(sorted(unknown))}")
        specs = (registry.resolve(robots) if isinstance(robots, str) else
                 [r if isinstance(r, RobotSpec) else registry.get(r) for r in robots])
        specs = _first_of_each(specs, key=lambda s: s.id)
        if not specs:
            raise EvalError("no robots to evaluate")
        parsed = parse_terrains(terrains) if isinstance(terrains, str) else [
            TerrainSpec.parse(t) if isinstance(t, str) else t for t in terrains]
        names = tuple(_first_of_each([str(t) for t in parsed], key=str))
        if not names:
            raise EvalError("no terrains to evaluate")
        attention = options.pop("attention", "auto")
        if not isinstance(attention, str):
            attention = tuple(str(t) for t in attention)
        setting_from = options.pop("setting_from", None)
        cfg = cls(policy=str(policy), robots=tuple(specs), terrains=names, attention=attention,
                  setting_from=None if setting_from is None else str(setting_from), **options)
        cfg.check()
        return cfg

    @classmethod
    def resumed_from(cls, results_dir: str | os.PathLike, **changes: Any) -> EvalConfig:
        """The configuration an earlier evaluation ran with (its ``results.json``), to run the
        same protocol again, e.g. on another policy: ``EvalConfig.resumed_from(d, policy=run)``.
        """
        path = Path(results_dir) / RESULTS_JSON
        try:
            stored = json.loads(path.read_text())["config"]
        except (OSError, ValueError, KeyError, TypeError) as exc:
            raise EvalError(f"{path}: not the results of a locodata evaluation ({exc})") from None
        specs = [RobotSpec.model_validate(stored["robot_specs"][rid]) for rid in stored["robots"]]
        options = {key: stored[key] for key in ("episodes", "seed", "workers", "batch",
                                                "command_vx", "command_from_data", "seconds",
                                                "setting_from", "pass_threshold")
                   if key in stored}
        asked = stored.get("attention")  # older results record only the terrains traced
        options["attention"] = (asked if isinstance(asked, str) else tuple(asked) if asked
                                else tuple(stored.get("attention_terrains") or ()) or "none")
        if stored.get("expert"):
            options["expert"] = stored["expert"]
        if stored.get("backend"):
            options["backend"] = stored["backend"]
        options.update(changes)
        return cls.build(options.pop("policy", stored["policy"]), specs, stored["terrains"],
                         **options)

    @property
    def is_expert(self) -> bool:
        """Whether the built-in experts are evaluated instead of a trained run."""
        return self.policy == "expert"

    def check(self) -> None:
        """Raise :class:`EvalError` naming the first bad option."""
        if int(self.episodes) < 1:
            raise EvalError(f"episodes must be at least 1, got {self.episodes}")
        if int(self.batch) < 1 or int(self.workers) < 0:
            raise EvalError("batch must be >= 1 and workers >= 0")
        if self.seconds is not None and not self.seconds > 0:
            raise EvalError(f"seconds must be positive, got {self.seconds}")
        vx = self.command_vx
        if isinstance(vx, bool) or not isinstance(vx, int | float | np.number):
            raise EvalError(f"command_vx must be a number (m/s), got {vx!r}"
                            " (speed ranges are for collection)")
        if not np.isfinite(vx):
            raise EvalError(f"command_vx must be finite, got {vx}")
        if self.backend not in BACKENDS:
            raise EvalError(f"unknown backend '{self.backend}' (one of {', '.join(BACKENDS)})")


def _first_of_each(items: list[Any], key: Any) -> list[Any]:
    """``items`` without repeats (by ``key``), in first-seen order: a robot or terrain named
    twice is evaluated once (its seeds would otherwise be counted twice)."""
    seen: dict[Any, Any] = {}
    for item in items:
        seen.setdefault(key(item), item)
    return list(seen.values())
