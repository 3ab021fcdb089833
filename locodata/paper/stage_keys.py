"""What a demo / reproduce stage was made from, so that a rerun reuses only matching outputs.

``locodata demo`` and ``locodata reproduce`` continue where they stopped: a finished run or
evaluation is reused. Each stage folder keeps ``stage.json`` with the key of its inputs (the
training config and the composed data's provenance; for an evaluation, the policy's weights
and the protocol). A rerun with other inputs (another scale, seed, or changed pools) is
refused with the way out, instead of silently reporting the old stage.

Example:
    >>> key = stage_key(kind="train", steps=150, data={"sources": []})
    >>> len(key)
    16
"""

from __future__ import annotations

import hashlib
import json
from pathlib import Path
from typing import Any

from locodata.errors import LocoDataError
from locodata.format.files import MANIFEST_NAME

STAGE_FILE = "stage.json"


class StageMismatchError(LocoDataError):
    """A stage folder holds an output made from other inputs than this run's."""


def stage_key(**inputs: Any) -> str:
    """A short hash of the stage's inputs (JSON, keys sorted)."""
    text = json.dumps(inputs, sort_keys=True, default=str)
    return hashlib.sha256(text.encode()).hexdigest()[:16]


def data_fingerprint(dataset_dir: Path) -> dict[str, Any]:
    """What a composed dataset was made from: its provenance and setting (not its timestamps)."""
    manifest = json.loads((Path(dataset_dir) / MANIFEST_NAME).read_text())
    return {"provenance": manifest.get("provenance"), "setting": manifest.get("setting"),
            "counts": manifest.get("counts")}


def stored_key(folder: Path) -> str | None:
    """The key a stage folder was made with (None: none stored, e.g. an older version)."""
    path = Path(folder) / STAGE_FILE
    if not path.exists():
        return None
    try:
        return str(json.loads(path.read_text())["key"])
    except (ValueError, KeyError, TypeError):
        return None


def check_stage(folder: Path, key: str, what: str) -> None:
    """Raise :class:`StageMismatchError` when ``folder`` was made with another key."""
    old = stored_key(folder)
    if old is not None and old != key:
        raise StageMismatchError(
            f"{folder}: {what} made from other inputs (scale, seed, data or policy) than this"
            f" run; use another --out, or delete {Path(folder).name} to redo it")


def write_stage(folder: Path, key: str, inputs: dict[str, Any]) -> None:
    """Record the key (and the inputs, for people) before the stage starts writing."""
    Path(folder).mkdir(parents=True, exist_ok=True)
    (Path(folder) / STAGE_FILE).write_text(
        json.dumps({"key": key, "inputs": inputs}, indent=1, sort_keys=True, default=str) + "\n")
