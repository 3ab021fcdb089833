"""What a collection run did: counts per robot × terrain cell."""

from __future__ import annotations

from dataclasses import asdict, dataclass, field
from typing import Any

from locodata.collect.runner import EpisodeResult


@dataclass
class CellSummary:
    """Counts for one robot × terrain cell."""

    robot_id: str
    terrain: str
    episodes: int = 0
    successes: int = 0
    falls: int = 0
    written: int = 0
    frames: int = 0
    speed_sum: float = 0.0

    @property
    def mean_speed(self) -> float:
        return self.speed_sum / max(self.episodes, 1)


@dataclass
class CollectSummary:
    """What a run did (only this invocation's episodes; ``skipped`` were done before)."""

    out: str
    total: int
    skipped: int = 0
    cells: dict[tuple[str, str], CellSummary] = field(default_factory=dict)
    elapsed: float = 0.0
    sim_steps: int = 0
    interrupted: bool = False

    @property
    def episodes(self) -> int:
        return sum(c.episodes for c in self.cells.values())

    @property
    def successes(self) -> int:
        return sum(c.successes for c in self.cells.values())

    @property
    def written(self) -> int:
        return sum(c.written for c in self.cells.values())

    def add(self, result: EpisodeResult, written: bool) -> None:
        key = (result.robot_id, result.terrain)
        cell = self.cells.setdefault(key, CellSummary(*key))
        cell.episodes += 1
        cell.successes += int(result.success)
        cell.falls += int(result.termination == "fall")
        cell.written += int(written)
        cell.frames += result.length if written else 0
        cell.speed_sum += result.mean_velocity[0]
        self.sim_steps += result.sim_steps

    def rows(self) -> list[dict[str, Any]]:
        """One dict per cell (robot, terrain, episodes, success_rate, falls, mean_vx, frames)."""
        return [
            {"robot": c.robot_id, "terrain": c.terrain, "episodes": c.episodes,
             "success_rate": c.successes / max(c.episodes, 1), "falls": c.falls,
             "mean_vx": round(c.mean_speed, 3), "written": c.written, "frames": c.frames}
            for c in self.cells.values()
        ]


def summary_dict(summary: CollectSummary) -> dict[str, Any]:
    """A JSON-serialisable view of a summary."""
    d = asdict(summary)
    d["cells"] = summary.rows()
    d.update(episodes=summary.episodes, successes=summary.successes, written=summary.written)
    return d
