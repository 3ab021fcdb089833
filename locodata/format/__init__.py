"""The locodata format: the standard itself, readable beside docs/format.md.

The pydantic models of the manifest, features and robots (:mod:`.models`), the standard
features (:mod:`.features`), the Arrow schemas of the tables (:mod:`.tables`), reading the
manifest and the episodes table (:mod:`.manifest`, :mod:`.episodes`), file names and durable
file writes (:mod:`.files`), terrain strings (:mod:`.terrain`), observation layouts
(:mod:`.layouts`), the dataset card (:mod:`.card`) and JSON Schema generation (:mod:`.schemas`).
Imports nothing of locodata above :mod:`locodata.errors`.
"""

from __future__ import annotations

from locodata.format.layouts import Layout, Term, get_layout, register_layout
from locodata.format.models import (
    FORMAT_VERSION,
    FeatureSpec,
    Manifest,
    Provenance,
    RobotSpec,
    Simulator,
)
from locodata.format.terrain import TerrainSpec

__all__ = [
    # the manifest and its parts
    "FORMAT_VERSION", "FeatureSpec", "Manifest", "Provenance", "RobotSpec", "Simulator",
    # terrain strings
    "TerrainSpec",
    # observation layouts
    "Layout", "Term", "get_layout", "register_layout",
]
