"""Reader entry points the fuzzers drive (run inside :mod:`rel_sandbox`'s worker).

Each function exercises one reader as a user would and returns something small and picklable
(a digest of what was read, or the problems found). Exceptions propagate: the sandbox sorts
them into ``error`` (a LocoDataError) and ``crash`` (anything else).
"""

from __future__ import annotations

import hashlib
import json
import os
from pathlib import Path
from typing import Any

import numpy as np

IGNORED_RECORD_KEYS = ("shard", "row_offset")


def dataset_digest(path: str) -> str:
    """sha256 over every episode record (placement columns left out) and every frame array."""
    import locodata

    return _digest(locodata.open(path))[0]


def _digest(ds: Any) -> tuple[str, bool]:
    """(digest, structure_ok): structure_ok says every episode's rows carry its own
    episode_index and frame_index 0..L-1 (what validate promises of a clean dataset)."""
    h = hashlib.sha256()
    structure_ok = True
    for rec in ds.episode_rows():
        arrays = ds.episode(rec["episode_index"])
        n = int(rec["length"])
        structure_ok &= bool(np.array_equal(arrays["frame_index"], np.arange(n))
                             and np.all(arrays["episode_index"] == rec["episode_index"]))
        body = {k: v for k, v in rec.items() if k not in IGNORED_RECORD_KEYS}
        h.update(json.dumps(body, sort_keys=True, default=str).encode())
        for name in sorted(arrays):
            a = np.ascontiguousarray(arrays[name])
            h.update(name.encode() + str(a.dtype).encode() + str(a.shape).encode())
            h.update(a.tobytes())
    return h.hexdigest(), structure_ok


def read_dataset(path: str) -> dict[str, Any]:
    """Open a dataset and read everything a trainer would: episodes, stats, loader batches."""
    import locodata
    from locodata.dataset.loader import Loader

    ds = locodata.open(path)
    digest, structure_ok = _digest(ds)
    stats = ds.stats
    loader = Loader(ds, batch_size=3, seed=1, normalize=stats is not None)
    batch = loader.sample()
    assert batch.obs.shape[:2] == batch.mask.shape
    chunk = next(iter(Loader(ds, batch_size=2, mode="chunks", window=8, seed=1)))
    assert chunk.obs.shape[:2] == (2, 8)
    ds.select(robot=sorted(ds.robots)[:1], success=True)
    return {"digest": digest, "structure_ok": structure_ok, "episodes": ds.num_episodes,
            "frames": ds.num_frames}


def validate_dataset(path: str, deep: bool = False) -> list[tuple[str, str, str]]:
    """``locodata.validate`` as (severity, file, message) tuples."""
    import locodata

    return [(p.severity, p.file, p.message) for p in locodata.validate(path, deep=deep)]


def _validate_output(out: str) -> list[str]:
    import locodata

    return [str(p) for p in locodata.validate(out) if p.severity == "error"]


def import_lerobot(src: str, out: str, mapping: str | None = None) -> dict[str, Any]:
    """LeRobot v3.0 folder -> locodata; returns the output's validation errors."""
    from locodata.converters.lerobot import from_lerobot

    ds = from_lerobot(src, out, mapping=mapping)
    return {"episodes": ds.num_episodes, "errors": _validate_output(out)}


def import_mcap(src: str, out: str, mapping: str | None = None) -> dict[str, Any]:
    """MCAP file(s) -> locodata; returns the output's validation errors."""
    from locodata.converters.mcap import from_mcap

    ds = from_mcap(src, out, mapping=mapping)
    return {"episodes": ds.num_episodes, "errors": _validate_output(out)}


def load_robot_spec(path: str) -> str:
    from locodata.format.models import RobotSpec

    return RobotSpec.from_file(path).id


def load_setting(path: str) -> str:
    from locodata.compose.settings import resolve_setting

    return resolve_setting(path).name


def load_lerobot_mapping(path: str) -> str:
    from locodata.converters.lerobot import load_mapping

    m = load_mapping(path)
    if m.robot is not None and m.robot.endswith((".json", ".yaml", ".yml")):
        m.robot_spec()
    return ",".join(sorted(m.features))


def load_mcap_mapping(path: str) -> str:
    from locodata.converters.mcap.mapping import load_mapping

    return ",".join(sorted(load_mapping(path).features))


def tree_digest(root: str) -> str:
    """sha256 of every file's relative path and bytes under ``root`` (to prove nothing changed)."""
    h = hashlib.sha256()
    base = Path(root)
    for p in sorted(base.rglob("*")):
        if p.is_file():
            h.update(str(p.relative_to(base)).encode())
            h.update(p.read_bytes())
    return h.hexdigest()


def leftovers(parent: str, name: str) -> list[str]:
    """Hidden staging folders/files a failed write left beside ``parent/name``."""
    return sorted(p for p in os.listdir(parent) if p.startswith(f".{name}."))
