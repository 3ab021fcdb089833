"""What a collection run will do: its validated configuration and the fixed order of its
episodes with their seeds (every seed derived from the run seed, robot id, terrain and episode
number, so the data does not depend on workers or backend).

Example:
    >>> config = CollectConfig.build("go1", "flat", episodes=2, seconds=2.0)  # doctest: +SKIP
    >>> [t.seed for t in plan_tasks(config)]                           # doctest: +SKIP
"""

from __future__ import annotations

import json
import os
import zlib
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from locodata import robots as registry
from locodata.errors import LocoDataError
from locodata.experts.base import DEFAULT_DART_NOISE
from locodata.experts.registry import make_expert
from locodata.format.features import resolve_scan_grid
from locodata.format.files import MANIFEST_NAME, sha256_file
from locodata.format.manifest import load_manifest
from locodata.format.models import RobotSpec, ScanGrid
from locodata.format.terrain import TerrainSpec, parse_terrains
from locodata.sim.robot_model import build_model, simulator_record
from locodata.sim.terrains import check_feasible, make_terrain

#: The DART noise std of an expert that declares none (``Expert.default_noise``).
DEFAULT_NOISE = DEFAULT_DART_NOISE


class CollectError(LocoDataError):
    """Bad collection arguments or an output that cannot be written or resumed."""


class ResumeMismatchError(CollectError):
    """A resumed output was collected with other parameters (``differences`` names them)."""

    def __init__(self, message: str, differences: list[str]) -> None:
        super().__init__(message)
        self.differences = differences


@dataclass(frozen=True)
class CellPlan:
    """How one (robot, terrain) cell is collected: its expert and what that expert resolved."""

    robot: str
    terrain: str
    expert: str  # the concrete expert: ``auto`` picks per terrain and robot
    mode: str  # the expert's mode on this terrain ("" for none)
    noise: float  # the DART sigma of its episodes
    command: tuple[float, float]  # the forward commands it is given and records (lo, hi)
    params: str = "{}"  # the expert's ``describe()`` as canonical JSON (episodes record it)


@dataclass(frozen=True)
class CollectConfig:
    """Everything that determines a collection run's data (stored in the manifest).

    ``noise`` is what was asked for (``None``: each expert's ``default_noise``); ``cells``
    what each (robot, terrain) cell resolved to.
    """

    robots: tuple[RobotSpec, ...]
    terrains: tuple[str, ...]
    episodes: int
    seconds: float
    expert: str = "auto"
    seed: int = 0
    noise: float | None = None
    pushes: bool = False
    successful_only: bool = False
    command_vx: tuple[float, float] = (1.0, 1.0)
    cells: tuple[CellPlan, ...] = ()
    expert_options: str = "{}"  # keyword options of the expert, as canonical JSON
    #: student-in-the-loop collection: a ``locodata train`` run that drives with probability
    #: ``1 - beta`` per step while the expert labels every state (None: the expert drives)
    student: str | None = None
    beta: float = 1.0
    student_weights: str | None = None  # sha256 of the student's weights when built
    #: the height scan every frame records (canonical JSON of a ScanGrid; None: no scan)
    height_scan: str | None = None

    @property
    def student_record(self) -> dict[str, Any] | None:
        """What the dataset records of the student: its run, its weights' sha256 and beta."""
        if self.student is None:
            return None
        return {"run": self.student, "weights_sha256": self.student_weights, "beta": self.beta}

    @property
    def scan_grid(self) -> ScanGrid | None:
        """The grid of the ``height_scan`` feature this run records (None: none)."""
        return None if self.height_scan is None else ScanGrid(**json.loads(self.height_scan))

    @property
    def options(self) -> dict[str, Any]:
        """The expert's keyword options (``make_expert(name, robot, terrain, **options)``)."""
        return json.loads(self.expert_options)

    @classmethod
    def build(
        cls,
        robots: str | Sequence[str | RobotSpec],
        terrains: str | Sequence[str | TerrainSpec],
        *,
        episodes: int = 10,
        seconds: float = 20.0,
        expert: str = "auto",
        seed: int = 0,
        noise: float | None = None,
        pushes: bool = False,
        successful_only: bool = False,
        command_vx: float | str | Sequence[float] = 1.0,
        expert_options: Mapping[str, Any] | None = None,
        student: str | os.PathLike | None = None,
        beta: float = 1.0,
        height_scan: bool | ScanGrid | Mapping[str, Any] | None = None,
    ) -> CollectConfig:
        """Validate the arguments (robots, terrains, feasibility, experts, models) up front.

        ``noise=None`` resolves per robot and terrain to the ``default_noise`` of the expert that
        runs there (``auto``: the one it picks for that robot and terrain); a number applies to
        every task. ``height_scan`` records a ``height_scan`` feature in every frame: True for
        the default grid (:data:`~locodata.format.features.DEFAULT_SCAN_GRID`), or a ScanGrid
        (or its fields as a dict).

        Raises:
            LocoDataError: one line naming what is wrong; nothing has been written.
        """

        if isinstance(robots, str):
            specs = registry.resolve(robots)
        else:
            specs = [r if isinstance(r, RobotSpec) else registry.get(r) for r in robots]
        if isinstance(terrains, str):
            terrain_specs = parse_terrains(terrains)
        else:
            terrain_specs = [t if isinstance(t, TerrainSpec) else TerrainSpec.parse(t)
                             for t in terrains]
        if not specs or not terrain_specs:
            raise CollectError("collect needs at least one robot and one terrain")
        if int(episodes) < 1:
            raise CollectError(f"episodes must be at least 1, got {episodes}")
        if not seconds > 0:
            raise CollectError(f"seconds must be positive, got {seconds}")
        if noise is not None and not noise >= 0:
            raise CollectError(f"noise must be >= 0, got {noise}")
        names = [str(t) for t in dict.fromkeys(str(t) for t in terrain_specs)]
        command_range = _parse_command(command_vx)
        if expert_options is not None and not isinstance(expert_options, Mapping):
            raise CollectError(f"expert options must be a JSON object, got {expert_options!r}")
        options = dict(expert_options or {})
        if not 0.0 <= float(beta) <= 1.0:
            raise CollectError(f"beta must be in [0, 1], got {beta}")
        if student is not None:
            student = str(_student_run(student))
        grid = _scan_grid(height_scan)
        if student is not None:
            grid = _student_grid(student, grid)
        cells = []
        for robot in specs:
            build_model(robot, "flat")
            for name in names:
                terrain = make_terrain(name)
                check_feasible(terrain, robot)
                agent = _expert(expert, robot, terrain, options)
                if student is not None and agent.searches:
                    raise CollectError(
                        f"expert '{agent.name}' on {robot.id} × {name} rewinds its episodes to"
                        " search, so it cannot label the states a student visits; collect"
                        " that cell with another expert (or without --student)")
                lo, hi = (agent.followed_command(v) for v in command_range)
                cells.append(CellPlan(
                    robot=robot.id, terrain=name, expert=agent.name,
                    mode=str(getattr(agent, "mode", "")),
                    noise=float(noise) if noise is not None else float(agent.default_noise),
                    command=(lo, hi), params=canonical_params(agent.describe())))
        return cls(
            robots=tuple(specs), terrains=tuple(names), episodes=int(episodes),
            seconds=float(seconds), expert=expert, seed=int(seed),
            noise=None if noise is None else float(noise),
            pushes=bool(pushes), successful_only=bool(successful_only),
            command_vx=command_range,
            cells=tuple(cells),
            expert_options=canonical_params(options),
            student=None if student is None else str(student), beta=float(beta),
            student_weights=None if student is None else _weights_sha256(str(student)),
            height_scan=None if grid is None else canonical_params(grid.model_dump()),
        )

    @classmethod
    def resumed_from(cls, dataset_dir: str | os.PathLike) -> CollectConfig:
        """The configuration a dataset written by ``locodata collect`` was collected with,
        rebuilt from its manifest (its robots' stored RobotSpecs included), so that
        ``collect(out, CollectConfig.resumed_from(out), resume=True)`` completes the run.

        Raises:
            CollectError: ``dataset_dir`` holds no dataset written by ``locodata collect``.
        """
        manifest = load_manifest(Path(dataset_dir) / MANIFEST_NAME)
        stored = (manifest.extra or {}).get("collect")
        if not isinstance(stored, dict) or "robots" not in stored:
            raise CollectError(f"{dataset_dir}: not a dataset written by locodata collect")
        specs = [manifest.robots[rid] for rid in stored["robots"]]
        vx = stored.get("command_vx", [1.0, 1.0])
        return cls.build(specs, stored["terrains"], episodes=stored["episodes"],
                         seconds=stored["seconds"], expert=stored.get("expert", "auto"),
                         seed=stored.get("seed", 0), noise=stored.get("noise"),
                         pushes=stored.get("pushes", False),
                         successful_only=stored.get("successful_only", False),
                         command_vx=vx, expert_options=stored.get("expert_options"),
                         student=(stored.get("student") or {}).get("run"),
                         beta=stored.get("beta", 1.0), height_scan=stored.get("height_scan"))

    def rebuilt(self, **changes: Any) -> CollectConfig:
        """This run's configuration built again (validated) with ``changes``, any of
        :meth:`build`'s keyword arguments, e.g. another student and beta for the next round."""
        args: dict[str, Any] = dict(
            episodes=self.episodes, seconds=self.seconds, expert=self.expert, seed=self.seed,
            noise=self.noise, pushes=self.pushes, successful_only=self.successful_only,
            command_vx=self.command_vx, expert_options=self.options, student=self.student,
            beta=self.beta, height_scan=self.scan_grid)
        args.update(changes)
        return type(self).build(list(self.robots), list(self.terrains), **args)

    def noise_for(self, terrain: str, robot_id: str | None = None) -> float:
        """The DART noise std of ``robot_id``'s episodes on ``terrain``.

        Without a robot: the terrain's σ, which its robots must share (experts may differ per
        robot on one terrain: ``auto`` runs the crawl and the trot side by side on stairs).
        """
        if self.noise is not None:
            return self.noise
        by_robot = {c.robot: c.noise for c in self.cells if c.terrain == terrain}
        if robot_id is not None:
            return by_robot.get(robot_id, DEFAULT_NOISE)
        values = set(by_robot.values())
        if len(values) > 1:
            raise CollectError(f"terrain '{terrain}' has a different default noise per robot"
                               f" ({by_robot}): ask for one robot's")
        return values.pop() if values else DEFAULT_NOISE

    def noise_by_terrain(self) -> dict[str, float | dict[str, float]]:
        """Each terrain's σ, or ``{robot id: σ}`` where its robots' experts differ."""
        out: dict[str, float | dict[str, float]] = {}
        for terrain in self.terrains:
            per_robot = {r.id: self.noise_for(terrain, r.id) for r in self.robots}
            values = set(per_robot.values())
            out[terrain] = values.pop() if len(values) == 1 else per_robot
        return out

    def fingerprint(self) -> dict[str, Any]:
        """The JSON-serialisable parameters a resumed run must match."""
        return {
            "robots": [r.id for r in self.robots],
            "terrains": list(self.terrains),
            "episodes": self.episodes,
            "seconds": self.seconds,
            "expert": self.expert,
            "seed": self.seed,
            "noise": self.noise,
            "noise_by_terrain": self.noise_by_terrain(),
            "pushes": self.pushes,
            "successful_only": self.successful_only,
            "command_vx": list(self.command_vx),
            "experts": self.by_cell(lambda c: c.expert),
            "expert_modes": self.by_cell(lambda c: c.mode),
            "commands": self.by_cell(lambda c: list(c.command)),
            "expert_params": self.by_cell(lambda c: json.loads(c.params)),
            "expert_options": self.options,
            "student": None if self.student is None else {
                "run": self.student, "weights_sha256": self.student_weights},
            "beta": self.beta,
            "height_scan": None if self.height_scan is None else json.loads(self.height_scan),
            "simulator": simulator_record().model_dump(mode="json"),
        }

    def by_cell(self, value: Callable[[CellPlan], Any]) -> dict[str, dict[str, Any]]:
        """``{robot id: {terrain: value(cell)}}`` over the run's cells."""
        out: dict[str, dict[str, Any]] = {}
        for cell in self.cells:
            out.setdefault(cell.robot, {})[cell.terrain] = value(cell)
        return out


@dataclass(frozen=True)
class EpisodeTask:
    """One episode to run: its position in the run's fixed order and its seed."""

    index: int
    robot: int
    terrain: str
    number: int
    seed: int



def _scan_grid(height_scan: bool | ScanGrid | Mapping[str, Any] | None) -> ScanGrid | None:
    try:
        return resolve_scan_grid(height_scan)
    except (TypeError, ValueError) as exc:
        raise CollectError(f"height scan grid {height_scan!r}: {exc}") from None


def _student_run(run: str | os.PathLike) -> Path:
    """The student's run folder, checked (a one-line error when it is not a training run)."""
    from locodata.bc.checkpoint import check_run_dir  # noqa: PLC0415 - the bc extra

    return check_run_dir(run).resolve()


def _student_grid(run: str, grid: ScanGrid | None) -> ScanGrid | None:
    """The scan a student-in-the-loop run records: the student's own when it reads one (a
    different grid asked for is refused), else what was asked for."""
    from locodata.bc.checkpoint import scan_grid  # noqa: PLC0415 - the bc extra

    wanted = scan_grid(run)
    if wanted is None:
        return grid
    if grid is not None and grid != wanted:
        raise CollectError(f"student {run} reads a height scan on {wanted.model_dump()}; the"
                           f" run asks for {grid.model_dump()}: collect with the student's grid")
    return wanted


def _weights_sha256(run: str) -> str:
    from locodata.bc.checkpoint import WEIGHTS_NAME  # noqa: PLC0415 - the bc extra

    return sha256_file(Path(run) / WEIGHTS_NAME)


def _expert(name: str, robot: RobotSpec, terrain: Any, options: dict[str, Any]) -> Any:
    """``make_expert`` with the run's options; a bad option is one line naming the expert."""
    try:
        return make_expert(name, robot, terrain, **options)
    except (TypeError, ValueError) as exc:
        raise CollectError(f"expert '{name}' on {robot.id} × {terrain.name}: bad expert"
                           f" options {options} ({exc})") from None


def canonical_params(params: dict[str, Any]) -> str:
    """An expert's ``describe()`` as the JSON a manifest stores and a resume compares."""
    return json.dumps(params, sort_keys=True)


def episode_seed(seed: int, robot_id: str, terrain: str, number: int) -> int:
    """The seed of one episode, independent of the other robots and terrains of the run."""
    ss = np.random.SeedSequence([int(seed) & 0xFFFFFFFF, zlib.crc32(robot_id.encode()),
                                 zlib.crc32(terrain.encode()), int(number)])
    return int(ss.generate_state(1)[0] & 0x7FFFFFFF)


def plan_tasks(config: CollectConfig) -> list[EpisodeTask]:
    """All episodes of a run in their fixed order: robot, then terrain, then episode."""
    tasks = []
    for r_i, robot in enumerate(config.robots):
        for terrain in config.terrains:
            for k in range(config.episodes):
                tasks.append(EpisodeTask(len(tasks), r_i, terrain, k,
                                         episode_seed(config.seed, robot.id, terrain, k)))
    return tasks


def _parse_command(command_vx: float | str | Sequence[float]) -> tuple[float, float]:
    if isinstance(command_vx, str):
        parts = command_vx.split(":")
        try:
            values = [float(p) for p in parts]
        except ValueError:
            raise CollectError(f"bad --command-vx '{command_vx}': use V or LO:HI") from None
    elif isinstance(command_vx, int | float):
        values = [float(command_vx)]
    else:
        values = [float(v) for v in command_vx]
    if len(values) == 1:
        values = values * 2
    if len(values) != 2 or not all(np.isfinite(values)) or values[0] > values[1]:
        raise CollectError(f"bad command_vx {command_vx}: one speed or LO:HI with LO <= HI")
    return values[0], values[1]
