"""Training settings: which robots contribute flat and which contribute stair data.

The paper's five presets (``PRESETS``), custom specs read from YAML/JSON (docs/settings.md),
the role of each robot in a setting (FO, SO, FS, ZS) and the label the paper prints for it.

Example:
    >>> resolve_setting(3).roles(["go1", "aliengo", "b1"])
    {'go1': 'FO', 'aliengo': 'SO', 'b1': 'ZS'}
    >>> paper_label(resolve_setting(5).role("b2"))
    'SO'
"""

from __future__ import annotations

import os
from collections.abc import Iterable, Mapping, Sequence
from pathlib import Path
from typing import Any

from pydantic import BaseModel, ConfigDict, Field, ValidationError, field_validator

from locodata.errors import SelectionError
from locodata.format.files import read_config_file
from locodata.format.models import Role

PAPER_STAIR_HEIGHTS = (0.13, 0.17)
#: The paper's table labels: robots trained on both skills (setting 5) are marked "SO".
PAPER_LABELS: dict[str, str] = {"FO": "FO", "SO": "SO", "FS": "SO", "ZS": "ZS"}


class SettingSpec(BaseModel):
    """Which robots contribute flat and stair data (the fields of a ``--spec`` file).

    Example:
        >>> SettingSpec(name="mine", flat=["go1"], stair=["b2"]).roles(["go1", "b2", "a1"])
        {'go1': 'FO', 'b2': 'SO', 'a1': 'ZS'}
    """

    model_config = ConfigDict(extra="forbid")

    name: str = Field(pattern=r"^[A-Za-z0-9][A-Za-z0-9_.\-]*$")
    description: str = ""
    flat: list[str] = Field(default_factory=list, description="robots contributing flat data")
    stair: list[str] = Field(default_factory=list, description="robots contributing stair data")
    stair_heights: list[float] | None = Field(
        default=None, description="step heights (m) the stair cells draw from; None = any"
    )
    episodes_per_group: int | None = Field(default=None, gt=0)

    @field_validator("flat", "stair")
    @classmethod
    def _unique_ids(cls, v: list[str]) -> list[str]:
        ids = [r.strip().lower() for r in v]
        if len(set(ids)) != len(ids):
            raise ValueError("a robot is listed twice")
        return ids

    @field_validator("stair_heights")
    @classmethod
    def _valid_heights(cls, v: list[float] | None) -> list[float] | None:
        if v is None:
            return None
        if not v or any(not 0.0 < h <= 0.5 for h in v):
            raise ValueError("stair heights must be in (0, 0.5] m")
        return sorted({round(float(h), 4) for h in v})

    def cells(self) -> list[tuple[str, str]]:
        """The robot × skill cells, flat ones first."""
        return [(r, "flat") for r in self.flat] + [(r, "stair") for r in self.stair]

    def role(self, robot_id: str) -> Role:
        """FO (flat only), SO (stair only), FS (both) or ZS (unseen)."""
        flat, stair = robot_id in self.flat, robot_id in self.stair
        return "FS" if flat and stair else "FO" if flat else "SO" if stair else "ZS"

    def roles(self, robot_ids: Iterable[str]) -> dict[str, Role]:
        """The role of each robot (every registry robot, in composed manifests)."""
        return {r: self.role(r) for r in robot_ids}

    def summary(self) -> str:
        """``flat from ...; stairs from ...``."""
        flat, stair = ", ".join(self.flat) or "none", ", ".join(self.stair) or "none"
        return f"flat from {flat}; stairs from {stair}"


def _preset(name: str, flat: list[str], stair: list[str], description: str) -> SettingSpec:
    return SettingSpec(name=name, description=description, flat=flat, stair=stair,
                       stair_heights=list(PAPER_STAIR_HEIGHTS))


#: The paper's five training settings (stairs at 13 and 17 cm).
PRESETS: dict[str, SettingSpec] = {
    "1": _preset("1", ["b2"], ["aliengo", "stoch3"],
                 "flat from B2; stairs from Aliengo and Stoch3"),
    "2": _preset("2", ["go1", "stoch3"], ["b2"],
                 "flat from Go1 and Stoch3; stairs from B2"),
    "3": _preset("3", ["go1"], ["aliengo", "stoch3"],
                 "flat from Go1; stairs from Aliengo and Stoch3"),
    "4": _preset("4", ["stoch3"], ["go1"],
                 "flat from Stoch3; stairs from Go1"),
    "5": _preset("5", ["aliengo", "b2", "stoch3"], ["aliengo", "b2", "stoch3"],
                 "flat and stairs from Aliengo, B2 and Stoch3"),
}


def paper_label(role: str) -> str:
    """The label the paper's tables use for a role (FS is printed as "SO")."""
    return PAPER_LABELS[role]


def load_setting_file(path: str | os.PathLike) -> SettingSpec:
    """Read a custom setting from YAML or JSON; ``name`` defaults to the file's stem."""
    p = Path(path)
    data = read_config_file(p, what="setting spec", error=SelectionError, default_format="yaml")
    if not isinstance(data, dict):
        raise SelectionError(f"{p}: a setting spec must be a mapping (name, flat, stair, ...)")
    data.setdefault("name", p.stem)
    return _spec_from_mapping(data, where=str(p))


def _spec_from_mapping(data: Mapping[str, Any], *, where: str) -> SettingSpec:
    try:
        spec = SettingSpec.model_validate(dict(data))
    except ValidationError as exc:
        err = exc.errors()[0]
        loc = ".".join(str(x) for x in err["loc"]) or "spec"
        raise SelectionError(f"{where}: setting field '{loc}': {err['msg']}") from None
    if not spec.cells():
        raise SelectionError(f"{where}: the setting names no flat or stair robots")
    if spec.name in PRESETS and spec.cells() != PRESETS[spec.name].cells():
        raise SelectionError(f"{where}: name '{spec.name}' is reserved for the paper's setting"
                             f" {spec.name}; choose another name")
    return spec


def resolve_setting(setting: int | str | os.PathLike | Mapping[str, Any] | SettingSpec
                    ) -> SettingSpec:
    """A preset number (1-5), a spec mapping, a YAML/JSON file path, or a SettingSpec."""
    if isinstance(setting, SettingSpec):
        return setting
    if isinstance(setting, Mapping):
        return _spec_from_mapping(setting, where="setting spec")
    if isinstance(setting, str | os.PathLike):
        key = os.fspath(setting).strip()
        if key in PRESETS:
            return PRESETS[key].model_copy(deep=True)
        if Path(key).is_file():
            return load_setting_file(key)
    elif isinstance(setting, int) and not isinstance(setting, bool) and str(setting) in PRESETS:
        return PRESETS[str(setting)].model_copy(deep=True)
    raise SelectionError(f"unknown setting '{setting}': use 1-5 or a YAML/JSON spec file")


def parse_stair_heights(value: str | Sequence[float]) -> list[float]:
    """``"0.13,0.17"`` or ``[0.13, 0.17]`` -> sorted heights in metres."""
    parts = value.split(",") if isinstance(value, str) else list(value)
    try:
        heights = [float(h) for h in parts if str(h).strip()]
    except ValueError:
        raise SelectionError(f"bad stair heights '{value}': use metres, e.g. 0.13,0.17") from None
    if not heights or any(not 0.0 < h <= 0.5 for h in heights):
        raise SelectionError(f"bad stair heights '{value}': each must be in (0, 0.5] m")
    return sorted({round(h, 4) for h in heights})

