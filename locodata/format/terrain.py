"""Terrain descriptions shared by the format, the simulator and evaluation.

A terrain is a kind plus parameters. Its canonical string is what the CLI takes and what the
episodes table stores in the ``terrain`` column:

- ``flat``
- ``stairs:<step_height m>`` (8 steps, tread 0.30 m unless given: ``stairs:0.17:tread=0.28``)
- ``slope:<degrees>`` and ``rough-slope:<degrees>`` (roughness 0.02 m unless given)

Example:
    >>> TerrainSpec.parse("stairs:0.17").params["tread"]
    0.3
    >>> str(TerrainSpec.parse("rough-slope:40"))
    'rough-slope:40'
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from typing import Any

from locodata.errors import TerrainError

STAIR_DEFAULTS = {"tread": 0.30, "num_steps": 8}
ROUGH_DEFAULTS = {"roughness": 0.02}
KINDS = ("flat", "stairs", "slope", "rough-slope")
SKILL_OF_KIND = {"flat": "flat", "stairs": "stair", "slope": "slope", "rough-slope": "slope"}


def _num(text: str, what: str, item: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise TerrainError(f"bad terrain '{item}': {what} '{text}' is not a number") from None
    if value != value or value in (float("inf"), float("-inf")):
        raise TerrainError(f"bad terrain '{item}': {what} must be finite")
    return value


def _fmt(x: float) -> str:
    return f"{x:.4f}".rstrip("0").rstrip(".")


@dataclass(frozen=True)
class TerrainSpec:
    """A terrain kind and its parameters (metres and degrees)."""

    kind: str
    params: dict[str, Any] = field(default_factory=dict)

    @classmethod
    def parse(cls, text: str) -> TerrainSpec:
        """Parse a terrain string; raises :class:`TerrainError` with the accepted syntax."""
        if not isinstance(text, str):
            raise TerrainError(f"terrain must be a string like 'flat' or 'stairs:0.13', got"
                               f" {type(text).__name__} {text!r:.40}")
        item = text.strip().lower()
        head, *rest = item.split(":")
        options = {}
        positional = []
        for part in rest:
            if "=" in part:
                k, v = part.split("=", 1)
                options[k] = _num(v, k, item)
            else:
                positional.append(part)
        if head == "flat" and not positional:
            return cls("flat", options)
        if head == "stairs" and len(positional) == 1:
            h = _num(positional[0], "step height", item)
            if not 0.0 < h <= 0.5:
                raise TerrainError(f"bad terrain '{item}': step height must be in (0, 0.5] m")
            p = {**STAIR_DEFAULTS, "step_height": h, **options}
            p["num_steps"] = int(p["num_steps"])
            if p["tread"] <= 0 or p["num_steps"] < 1:
                raise TerrainError(f"bad terrain '{item}': tread and num_steps must be positive")
            return cls("stairs", p)
        if head in ("slope", "rough-slope") and len(positional) == 1:
            deg = _num(positional[0], "angle", item)
            if not 0.0 <= deg < 60.0:
                raise TerrainError(f"bad terrain '{item}': slope angle must be in [0, 60) degrees")
            p = {"degrees": deg, **options}
            if head == "rough-slope":
                p = {**ROUGH_DEFAULTS, **p}
            return cls(head, p)
        raise TerrainError(
            f"bad terrain '{text}': use flat, stairs:<m>, slope:<deg> or rough-slope:<deg>"
        )

    @property
    def skill(self) -> str:
        """The default skill name for data collected on this terrain."""
        return SKILL_OF_KIND.get(self.kind, self.kind)

    def __str__(self) -> str:
        if self.kind == "flat":
            base = "flat"
            defaults: dict[str, Any] = {}
        elif self.kind == "stairs":
            base = f"stairs:{_fmt(self.params['step_height'])}"
            defaults = {**STAIR_DEFAULTS, "step_height": self.params["step_height"]}
        elif self.kind in ("slope", "rough-slope"):
            base = f"{self.kind}:{_fmt(self.params['degrees'])}"
            defaults = {"degrees": self.params["degrees"]}
            if self.kind == "rough-slope":
                defaults.update(ROUGH_DEFAULTS)
        else:
            return self.kind
        extras = [
            f"{k}={_fmt(float(v))}"
            for k, v in sorted(self.params.items())
            if k not in defaults or float(defaults[k]) != float(v)
        ]
        return ":".join([base, *extras])

    def to_json(self) -> str:
        """Parameters as canonical JSON (stored in the episodes table)."""
        return json.dumps({"kind": self.kind, **self.params}, sort_keys=True)


def parse_terrains(text: str) -> list[TerrainSpec]:
    """Parse a comma-separated terrain list."""
    out = [TerrainSpec.parse(t) for t in text.split(",") if t.strip()]
    if not out:
        raise TerrainError("no terrains given")
    return out
