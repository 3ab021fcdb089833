"""Evaluation results: per-episode records, per-cell summaries, and their markdown/CSV/JSON forms.

A *cell* is one robot × terrain. Its row in the paper-style table is ✓ when the success rate
reaches ``pass_threshold`` (0.5 by default; with one episode per cell this is the paper's binary
success). The JSON form holds everything (configuration, cells, episodes, machine, timing) and
:meth:`EvalResults.load` reads a results folder back, traces included, so plots can be redrawn.

Example:
    >>> res = EvalResults.load("eval-out/")                         # doctest: +SKIP
    >>> print(res.to_markdown())                                    # doctest: +SKIP
"""

from __future__ import annotations

import csv
import io
import json
import math
import os
from dataclasses import asdict, dataclass, field, fields
from pathlib import Path
from typing import Any

import numpy as np

from locodata.errors import FormatError, LocoDataError

RESULTS_JSON = "results.json"
RESULTS_MD = "results.md"
RESULTS_CSV = "results.csv"
EPISODES_CSV = "episodes.csv"
TRACES_NPZ = "traces.npz"
CHECK, CROSS = "✓", "✗"


@dataclass
class EpisodeRecord:
    """One evaluated episode."""

    robot: str
    terrain: str
    episode: int
    seed: int
    command: list[float]
    seconds: float
    success: bool
    termination: str
    steps: int
    duration: float
    mean_velocity: list[float]
    progress: float | None = None
    steps_climbed: int | None = None
    max_base_x: float = 0.0


@dataclass
class CellResult:
    """One robot × terrain: success rate over its episodes and the command it ran with."""

    robot: str
    terrain: str
    role: str
    label: str
    command: list[float]
    command_source: str
    seconds: float
    episodes: int = 0
    successes: int = 0
    falls: int = 0
    mean_vx: float = 0.0
    speed_error: float | None = None
    progress: float | None = None
    steps_climbed: float | None = None
    mean_duration: float = 0.0
    pass_threshold: float = 0.5

    @property
    def success_rate(self) -> float:
        return self.successes / self.episodes if self.episodes else 0.0

    @property
    def passed(self) -> bool:
        return self.episodes > 0 and self.success_rate >= self.pass_threshold - 1e-12

    def mark(self, fractions: bool = True) -> str:
        """``✓`` / ``✗``, with ``k/K`` when the cell has more than one episode."""
        sym = CHECK if self.passed else CROSS
        return f"{sym} {self.successes}/{self.episodes}" if fractions and self.episodes > 1 else sym

    def to_dict(self) -> dict[str, Any]:
        d = asdict(self)
        d.update(success_rate=round(self.success_rate, 6), passed=self.passed)
        return d

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> CellResult:
        names = {f.name for f in fields(cls)}
        return cls(**{k: v for k, v in d.items() if k in names})

    def add(self, records: list[EpisodeRecord]) -> None:
        """Fill the summary from the cell's episodes."""
        self.episodes = len(records)
        self.successes = sum(r.success for r in records)
        self.falls = sum(r.termination == "fall" for r in records)
        if not records:
            return
        self.mean_vx = round(float(np.mean([r.mean_velocity[0] for r in records])), 4)
        self.mean_duration = round(float(np.mean([r.duration for r in records])), 3)
        cmd = float(self.command[0])
        if self.terrain == "flat" and abs(cmd) > 1e-9:
            # per episode, so that one too fast and one too slow episode do not cancel
            self.speed_error = round(float(np.mean(
                [abs(r.mean_velocity[0] - cmd) for r in records])) / abs(cmd), 4)
        prog = [r.progress for r in records if r.progress is not None]
        if prog:
            self.progress = round(float(np.mean(prog)), 4)
        climbed = [r.steps_climbed for r in records if r.steps_climbed is not None]
        if climbed:
            self.steps_climbed = round(float(np.mean(climbed)), 3)


@dataclass
class Trace:
    """The signals of one episode (the first of its cell) that the plots draw."""

    time: np.ndarray  # [T]
    base_pos: np.ndarray  # [T, 3]
    foot_contact: np.ndarray  # [T, 4]
    qpos: np.ndarray | None = None  # [T, nq] (frames)
    attention: dict[str, np.ndarray] = field(default_factory=dict)  # block -> [heads, W] mean


@dataclass
class EvalResults:
    """Everything one evaluation produced (see the module docstring)."""

    config: dict[str, Any]
    cells: list[CellResult]
    episodes: list[EpisodeRecord]
    traces: dict[tuple[str, str], Trace] = field(default_factory=dict)
    machine: dict[str, Any] = field(default_factory=dict)
    elapsed_s: float = 0.0

    # ------------------------------------------------------------------------- access
    @property
    def robots(self) -> list[str]:
        return list(dict.fromkeys(c.robot for c in self.cells))

    @property
    def terrains(self) -> list[str]:
        return list(dict.fromkeys(c.terrain for c in self.cells))

    def cell(self, robot: str, terrain: str) -> CellResult:
        for c in self.cells:
            if c.robot == robot and c.terrain == terrain:
                return c
        raise LocoDataError(f"no result for robot '{robot}' on terrain '{terrain}'")

    def role(self, robot: str) -> str:
        """The paper's label of a robot, with our role beside it when they differ (SO (FS))."""
        cell = next((c for c in self.cells if c.robot == robot), None)
        if cell is None or not cell.role:
            return ""
        return cell.label if cell.label == cell.role else f"{cell.label} ({cell.role})"

    def success_matrix(self) -> np.ndarray:
        """Success rates ``[robots, terrains]`` in table order."""
        return np.array([[self.cell(r, t).success_rate for t in self.terrains]
                         for r in self.robots])

    # ------------------------------------------------------------------------- formats
    def to_markdown(self, *, title: str | None = None) -> str:
        """The paper-style table (✓/✗ per robot × terrain) with the commands used."""
        terrains = self.terrains
        lines = []
        if title:
            lines += [f"### {title}", ""]
        head = ["Robot", "Mode", *terrains]
        lines.append("| " + " | ".join(head) + " |")
        lines.append("|" + "|".join(["---"] * 2 + [":---:"] * len(terrains)) + "|")
        for r in self.robots:
            row = [r, self.role(r) or "—"]
            for t in terrains:
                c = self.cell(r, t)
                text = c.mark()
                if t == "flat":
                    text += f" {c.mean_vx:.2f} m/s"
                row.append(text)
            lines.append("| " + " | ".join(row) + " |")
        lines.append("")
        lines.append(self.commands_note())
        if self.config.get("note"):  # e.g. why the modes are unknown
            lines += ["", f"Note: {self.config['note']}."]
        return "\n".join(lines) + "\n"

    def commands_note(self) -> str:
        """One line per terrain: the command and time limit it was evaluated with."""
        parts = []
        for t in self.terrains:
            by_vx: dict[float, list[Any]] = {}
            for c in self.cells:
                if c.terrain == t:
                    by_vx.setdefault(round(float(c.command[0]), 3), []).append(c)
            # one clause per commanded speed, so each speed stands next to its own time limits
            # (cells of one terrain differ when experts clamp the command differently)
            clauses = []
            for vx, cells in sorted(by_vx.items()):
                secs = ", ".join(f"{s:g}" for s in sorted({round(c.seconds, 1) for c in cells}))
                sources = "; ".join(sorted({c.command_source for c in cells}))
                clauses.append(f"vx {vx:g} m/s ({sources}), limit {secs} s")
            parts.append(f"`{t}`: " + " and ".join(clauses))
        k = max((c.episodes for c in self.cells), default=0)
        thr = self.cells[0].pass_threshold if self.cells else 0.5
        return (f"Commands: {'; '.join(parts)}. {k} episode(s) per cell; ✓ = success rate ≥"
                f" {thr:g}.")

    def to_csv(self) -> str:
        """One row per cell."""
        cols = ["robot", "role", "label", "terrain", "command_vx", "command_vy", "command_wz",
                "command_source", "seconds", "episodes", "successes", "success_rate", "passed",
                "falls", "mean_vx", "speed_error", "progress", "steps_climbed", "mean_duration"]
        buf = io.StringIO()
        w = csv.writer(buf, lineterminator="\n")
        w.writerow(cols)
        for c in self.cells:
            d = c.to_dict()
            d.update(command_vx=c.command[0], command_vy=c.command[1], command_wz=c.command[2])
            w.writerow(["" if d[k] is None else d[k] for k in cols])
        return buf.getvalue()

    def episodes_csv(self) -> str:
        """One row per episode."""
        cols = [f.name for f in fields(EpisodeRecord)]
        buf = io.StringIO()
        w = csv.writer(buf, lineterminator="\n")
        w.writerow(cols)
        for e in self.episodes:
            d = asdict(e)
            w.writerow([json.dumps(d[k]) if isinstance(d[k], list) else
                        "" if d[k] is None else d[k] for k in cols])
        return buf.getvalue()

    def to_dict(self) -> dict[str, Any]:
        return {
            "format": "locodata-eval", "version": 1, "config": self.config,
            "machine": self.machine, "elapsed_s": round(self.elapsed_s, 3),
            "cells": [c.to_dict() for c in self.cells],
            "episodes": [asdict(e) for e in self.episodes],
        }

    def to_json(self) -> str:
        return json.dumps(self.to_dict(), indent=2, default=_json_default) + "\n"

    # ------------------------------------------------------------------------- files
    def save(self, out: str | os.PathLike) -> dict[str, Path]:
        """Write results.md, results.csv, episodes.csv, results.json and traces.npz."""
        root = Path(out)
        root.mkdir(parents=True, exist_ok=True)
        files = {
            "markdown": root / RESULTS_MD, "csv": root / RESULTS_CSV,
            "episodes_csv": root / EPISODES_CSV, "json": root / RESULTS_JSON,
        }
        files["markdown"].write_text(self.to_markdown(title=self.config.get("title")))
        files["csv"].write_text(self.to_csv())
        files["episodes_csv"].write_text(self.episodes_csv())
        files["json"].write_text(self.to_json())
        if self.traces:
            files["traces"] = root / TRACES_NPZ
            np.savez_compressed(files["traces"], **_flatten_traces(self.traces))
        return files

    @classmethod
    def load(cls, out: str | os.PathLike) -> EvalResults:
        """Read a folder written by :meth:`save`."""
        root = Path(out)
        path = root / RESULTS_JSON
        try:
            d = json.loads(path.read_text())
        except FileNotFoundError:
            raise LocoDataError(f"{path}: missing (not an evaluation output folder)") from None
        except ValueError as exc:
            raise FormatError(f"{path}: not valid JSON ({exc})") from None
        if d.get("format") != "locodata-eval":
            raise FormatError(f"{path}: not a locodata evaluation result")
        traces = {}
        if (root / TRACES_NPZ).exists():
            with np.load(root / TRACES_NPZ) as z:
                traces = _unflatten_traces({k: z[k] for k in z.files})
        return cls(
            config=d["config"], cells=[CellResult.from_dict(c) for c in d["cells"]],
            episodes=[EpisodeRecord(**e) for e in d["episodes"]], traces=traces,
            machine=d.get("machine", {}), elapsed_s=float(d.get("elapsed_s", 0.0)),
        )


def _json_default(o: Any) -> Any:
    if isinstance(o, np.generic):
        return o.item()
    if isinstance(o, np.ndarray):
        return o.tolist()
    if isinstance(o, float) and not math.isfinite(o):
        return None
    raise TypeError(f"not JSON serialisable: {type(o).__name__}")


def _flatten_traces(traces: dict[tuple[str, str], Trace]) -> dict[str, np.ndarray]:
    out: dict[str, np.ndarray] = {}
    for i, ((robot, terrain), tr) in enumerate(traces.items()):
        p = f"t{i}"
        out[f"{p}.key"] = np.array([robot, terrain])
        out[f"{p}.time"] = tr.time
        out[f"{p}.base_pos"] = tr.base_pos
        out[f"{p}.foot_contact"] = tr.foot_contact
        if tr.qpos is not None:
            out[f"{p}.qpos"] = tr.qpos
        for block, w in tr.attention.items():
            out[f"{p}.attention.{block}"] = w
    return out


def _unflatten_traces(flat: dict[str, np.ndarray]) -> dict[tuple[str, str], Trace]:
    prefixes = sorted({k.split(".", 1)[0] for k in flat}, key=lambda p: int(p[1:]))
    out = {}
    for p in prefixes:
        robot, terrain = (str(x) for x in flat[f"{p}.key"])
        attention = {k.rsplit(".", 1)[1]: v for k, v in flat.items()
                     if k.startswith(f"{p}.attention.")}
        out[(robot, terrain)] = Trace(
            time=flat[f"{p}.time"], base_pos=flat[f"{p}.base_pos"],
            foot_contact=flat[f"{p}.foot_contact"], qpos=flat.get(f"{p}.qpos"),
            attention=attention,
        )
    return out
