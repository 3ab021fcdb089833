"""Experts: the registry, ``make_expert`` and the ``auto`` choice per terrain.

Built in: ``trot`` (flat ground and slopes, and stairs within its measured envelope: ``auto``
picks it there per robot) and ``stairs`` (the crawl); the registry imports each on first use
(:data:`PLUGIN_MODULES`). Register your own with :func:`register_expert`. External RL
experts: ``onnx:PATH``, ``torchscript:PATH`` or ``policy:PATH`` (by file suffix), see
:mod:`locodata.experts.policy_file`.

Example:
    >>> from locodata import robots
    >>> make_expert("auto", robots.get("go1"), "flat").name
    'trot'
"""

from __future__ import annotations

import importlib
import importlib.util
from collections.abc import Callable

from locodata.experts.base import Expert, ExpertError
from locodata.experts.policy_file import PolicyFileExpert
from locodata.experts.trot.stairs_mode import trot_climbs
from locodata.format.models import RobotSpec
from locodata.format.terrain import TerrainSpec
from locodata.sim.terrains import Terrain, make_terrain

ExpertFactory = Callable[..., Expert]

_REGISTRY: dict[str, ExpertFactory] = {}
#: Which built-in expert ``auto`` picks for each terrain kind (on stairs, robots inside the
#: trot's measured envelope get the trot instead: :func:`resolve_expert_name`).
AUTO_EXPERTS: dict[str, str] = {"flat": "trot", "slope": "trot", "rough-slope": "trot",
                                "stairs": "stairs"}
#: Where each built-in expert's factory lives (``module:attribute``), imported on first use, so
#: that the registry imports no expert and no expert imports the registry.
PLUGIN_MODULES: dict[str, str] = {"trot": "locodata.experts.trot.expert:TrotExpert",
                                  "stairs": "locodata.experts.crawl.expert:StairsExpert"}
POLICY_PREFIXES = ("onnx:", "torchscript:", "policy:")


def register_expert(name: str, factory: ExpertFactory, *, overwrite: bool = False) -> None:
    """Register an expert factory ``factory(robot, terrain, **options) -> Expert``."""
    if name in _REGISTRY and not overwrite:
        raise ExpertError(f"expert '{name}' is already registered")
    _REGISTRY[name] = factory


def _load_plugin(name: str) -> None:
    where = PLUGIN_MODULES.get(name)
    if name in _REGISTRY or where is None:
        return
    module, _, attribute = where.partition(":")
    if importlib.util.find_spec(module) is not None:
        factory = getattr(importlib.import_module(module), attribute, None)
        if factory is not None:
            register_expert(name, factory)


def available_experts() -> list[str]:
    """Names usable with :func:`make_expert` right now (besides ``auto`` and policy files)."""
    for name in PLUGIN_MODULES:
        _load_plugin(name)
    return sorted(_REGISTRY)


def resolve_expert_name(name: str, terrain: Terrain | TerrainSpec | str,
                        robot: RobotSpec | None = None) -> str:
    """The concrete expert name for ``name`` on a terrain (``auto`` → per terrain kind).

    On stairs, ``auto`` with a robot picks the trot (its stairs mode) inside the measured
    envelope of :func:`~locodata.experts.trot.stairs_mode.trot_climbs` and the ``stairs`` crawl
    elsewhere.
    """
    t = make_terrain(terrain)
    if name != "auto":
        return name
    if robot is not None and trot_climbs(robot, t):
        return "trot"
    chosen = AUTO_EXPERTS.get(t.kind)
    if chosen is None:
        raise ExpertError(f"expert 'auto': no built-in expert for terrain '{t.name}'")
    _load_plugin(chosen)
    if chosen not in _REGISTRY:
        raise ExpertError(
            f"expert 'auto' on terrain '{t.name}' needs the built-in '{chosen}' expert, which is"
            f" not available yet (use --expert trot to force the flat trot, or a policy file)"
        )
    return chosen


def make_expert(name: str, robot: RobotSpec, terrain: Terrain | TerrainSpec | str,
                **options) -> Expert:
    """Build an expert by name for a robot on a terrain.

    Args:
        name: ``auto``, a registered name (``trot``, ``stairs``), or ``onnx:PATH`` /
            ``torchscript:PATH`` / ``policy:PATH`` for an external policy file.
        robot: the robot.
        terrain: the terrain (string, TerrainSpec or Terrain).
        **options: passed to the factory (e.g. ``adapter=`` for policy files).

    Raises:
        ExpertError: unknown name, or ``auto`` on a terrain whose expert does not exist.
    """
    t = make_terrain(terrain)
    if name.startswith(POLICY_PREFIXES):

        kind, _, path = name.partition(":")
        return PolicyFileExpert(path, robot, t, kind=None if kind == "policy" else kind,
                                **options)
    concrete = resolve_expert_name(name, t, robot)
    _load_plugin(concrete)
    factory = _REGISTRY.get(concrete)
    if factory is None:
        known = ", ".join(["auto", *available_experts(), "onnx:PATH", "torchscript:PATH"])
        raise ExpertError(f"unknown expert '{name}' (known: {known})")
    return factory(robot, t, **options)
