"""Resuming a collection stored by an older release: its fingerprint as this release writes it.

Each release added fields to the fingerprint of ``locodata collect`` (what the run's data
depends on, stored in the manifest's ``extra.collect``). A field missing from a stored run is
filled with what that release did, so a resume compares like with like: it goes on when
nothing changed for the run's cells, and refuses with a hint when something did.

Example:
    >>> stored = {"expert": "auto", "robots": ["b2"], "terrains": ["slope:15"],
    ...           "command_vx": [1.0, 1.0]}
    >>> stored_as_today(stored, None)["expert_modes"]
    {'b2': {'slope:15': ''}}
"""

from __future__ import annotations

from typing import Any

from locodata.experts.base import ExpertError
from locodata.experts.registry import resolve_expert_name
from locodata.experts.trot.stairs_mode import STAIRS_COMMAND_RANGE

#: Why a resume that differs in a field is refused, when the reason is a change of release.
HINTS = {
    "experts": "the expert of some robot and terrain differs: `auto` on stairs now runs the"
               " trot's stairs mode for larger robots; use a new --out, or --expert stairs"
               " to keep the crawl",
    "noise_by_terrain": "an expert's default noise differs from the stored run's: the stair"
                        " crawl's is now 0.02; use a new --out",
    "expert_modes": "the mode of some cell's expert differs: the trot now runs its stairs mode"
                    " on ramps of 10° or more too; use a new --out",
    "commands": "the command some cell's expert is given differs: the stair crawl now gets and"
                " records 0.05 m/s, the speed it walks at; use a new --out",
    "simulator": "the stored episodes were simulated by another physics engine release (or"
                 " one that was not recorded) than the installed one; physics outcomes differ"
                 " between releases, so use a new --out",
    "expert_params": "the parameters of some cell's expert differ from those its stored"
                     " episodes ran with (the stair crawl, for one, now checks each leg step"
                     " on the episode itself: `episode_search`); use a new --out",
}


def stored_as_today(stored: dict[str, Any], config: Any,
                    episode_params: dict[str, dict[str, Any]] | None = None) -> dict[str, Any]:
    """``stored`` with the fields older releases did not store filled as they behaved.

    ``episode_params`` (``{robot: {terrain: expert params}}``, from the stored episodes' own
    record) fills ``expert_params``; a cell with no stored episode takes the config's.
    """
    out = dict(stored)
    out.setdefault("simulator", None)  # not recorded before the engine release was
    out.setdefault("expert_options", {})  # before expert options: none could be given
    out.setdefault("student", None)  # before student-in-the-loop collection: the expert drove
    out.setdefault("beta", 1.0)
    out.setdefault("height_scan", None)  # before height scans: none was recorded
    if "experts" not in out:  # before ``auto`` chose per robot: per terrain alone
        out["experts"] = _terrain_only_experts(out, config)
    if "expert_modes" not in out:  # before modes: the trot's stairs mode on stairs only
        out["expert_modes"] = _stairs_only_modes(out["experts"])
    if "commands" not in out:  # before per-cell commands: only the stairs mode clamped
        out["commands"] = _stairs_mode_commands(out)
    if "expert_params" not in out and config is not None:
        wanted = config.fingerprint()["expert_params"]
        ran = episode_params or {}
        out["expert_params"] = {robot: {terrain: ran.get(robot, {}).get(terrain, params)
                                        for terrain, params in cells.items()}
                                for robot, cells in wanted.items()}
    return out


def mismatch_hint(diff: list[str], stored: dict[str, Any]) -> str:
    """`` (why)`` for the first differing field with a known reason, else ``""``."""
    if "simulator" in diff:
        return f" (stored under {engine_text(stored.get('simulator'))}; {HINTS['simulator']})"
    if "noise" in diff and stored.get("noise") is not None:
        return f" (the stored run used --noise {stored['noise']:g})"
    for key in ("simulator", "experts", "noise_by_terrain", "expert_modes", "commands",
                "expert_params"):
        if key in diff:
            return f" ({HINTS[key]})"
    return ""


def engine_text(simulator: dict[str, Any] | None) -> str:
    """``'mujoco 4.2.0'`` for a recorded simulator, ``'an unrecorded engine'`` for None."""
    if not simulator:
        return "an unrecorded engine"
    return f"{simulator.get('name', '?')} {simulator.get('version', '?')}"


def _terrain_only_experts(stored: dict[str, Any], config: Any) -> dict[str, dict[str, str]]:

    expert = str(stored.get("expert", getattr(config, "expert", "auto")))
    out: dict[str, dict[str, str]] = {}
    for robot in stored.get("robots", []):
        for terrain in stored.get("terrains", []):
            try:
                name = resolve_expert_name(expert, terrain)
            except ExpertError:
                name = "?"
            out.setdefault(robot, {})[terrain] = name
    return out


def _stairs_only_modes(experts: dict[str, dict[str, str]]) -> dict[str, dict[str, str]]:
    return {robot: {terrain: "stairs" if name == "trot" and terrain.startswith("stairs") else ""
                    for terrain, name in cells.items()}
            for robot, cells in experts.items()}


def _stairs_mode_commands(stored: dict[str, Any]) -> dict[str, dict[str, list[float]]]:

    lo, hi = STAIRS_COMMAND_RANGE
    asked = [float(v) for v in stored.get("command_vx", [1.0, 1.0])]
    out: dict[str, dict[str, list[float]]] = {}
    for robot, cells in stored["expert_modes"].items():
        for terrain, mode in cells.items():
            clamp = mode == "stairs" and stored["experts"][robot][terrain] == "trot"
            out.setdefault(robot, {})[terrain] = [min(max(v, lo), hi) if clamp else v
                                                  for v in asked]
    return out
