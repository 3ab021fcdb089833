"""locodata → MCAP: one file per episode, zstd chunks, summary, metadata records.

Each file holds the episode's frames on the channels of :mod:`.mcap_channels` (log time =
``frame_index / fps`` from the episode start, sequence = ``frame_index``) and three metadata
records: ``locodata.dataset`` (the manifest without its file lists, plus the export id),
``locodata.robot`` (the episode's RobotSpec) and ``locodata.episode`` (the episode record).
"""

from __future__ import annotations

import json
import os
import uuid
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np

from locodata.converters.mcap.channels import Channel
from locodata.converters.mcap.common import (
    EXPORT_FORMAT,
    EXPORT_VERSION,
    META_DATASET,
    META_EPISODE,
    META_ROBOT,
    McapConversionError,
    frame_stamps,
    require_mcap,
)
from locodata.converters.mcap.plan import channel_plan, schema_record
from locodata.converters.mcap.schemas import PROFILES
from locodata.converters.staging import check_target, staged_output
from locodata.dataset.opener import open_dataset
from locodata.dataset.reader import Dataset
from locodata.format.models import FeatureSpec, Manifest, RobotSpec
from locodata.version import __version__

CHUNK_SIZE = 4 * 1024 * 1024
_MANIFEST_FILE_FIELDS = ("shards", "episodes_file", "stats", "counts")


def episode_file_name(episode_index: int) -> str:
    """``episode_000042.mcap`` for episode 42."""
    return f"episode_{episode_index:06d}.mcap"


def dataset_record(manifest: Manifest, *, profile: str, export_id: str, episodes: int) -> dict:
    """The ``locodata.dataset`` record: manifest minus file lists, plus export facts."""
    body = manifest.model_dump(mode="json", exclude=set(_MANIFEST_FILE_FIELDS))
    return {
        "manifest": body,
        "export": {"id": export_id, "profile": profile, "episodes": episodes,
                   "tool": f"locodata {__version__}"},
    }


def _metadata(kind: str, obj: Any, readable: Mapping[str, Any] | None = None) -> dict[str, str]:
    out = {"format": EXPORT_FORMAT, "format_version": EXPORT_VERSION, "kind": kind,
           "json": json.dumps(obj)}
    for k, v in (readable or {}).items():
        out[k] = v if isinstance(v, str) else json.dumps(v)
    return out


def write_episode(
    path: Path,
    *,
    profile: str,
    fps: float,
    features: Mapping[str, FeatureSpec],
    spec: RobotSpec,
    record: dict[str, Any],
    arrays: Mapping[str, np.ndarray],
    dataset_meta: dict[str, Any],
    chunk_size: int = CHUNK_SIZE,
) -> None:
    """Write one episode file (``arrays`` holds every feature as ``[L, width]``)."""
    from mcap.writer import CompressionType, Writer  # noqa: PLC0415 - mcap (the mcap extra)

    length = int(record["length"])
    if spec.num_joints != features["joint_pos"].width:
        raise McapConversionError(
            f"robot '{spec.id}' has {spec.num_joints} joints, joint_pos has "
            f"{features['joint_pos'].width} values"
        )
    plan = channel_plan(profile, features, spec)
    t_ns, sec, nsec = frame_stamps(length, fps)
    payloads = [ch.encode(arrays, sec, nsec) for ch in plan]
    with open(path, "wb") as f:
        writer = Writer(f, chunk_size=chunk_size, compression=CompressionType.ZSTD)
        writer.start(profile="ros2" if profile == "ros2" else "",
                     library=f"locodata {__version__}")
        ids = _register(writer, profile, plan)
        writer.add_metadata(META_DATASET, _metadata("dataset", dataset_meta))
        writer.add_metadata(META_ROBOT, _metadata("robot", spec.model_dump(mode="json"),
                                                  {"id": spec.id}))
        readable = {k: record[k] for k in ("robot_id", "terrain", "skill", "length", "success",
                                           "termination")}
        writer.add_metadata(META_EPISODE, _metadata("episode", record, readable))
        add = writer.add_message
        for i, t in enumerate(t_ns.tolist()):
            for cid, msgs in zip(ids, payloads, strict=True):
                add(cid, log_time=t, data=msgs[i], publish_time=t, sequence=i)
        writer.finish()


def _register(writer: Any, profile: str, plan: list[Channel]) -> list[int]:
    schema_ids: dict[str, int] = {}
    ids = []
    for ch in plan:
        if ch.schema_name not in schema_ids:
            encoding, data = schema_record(profile, ch)
            schema_ids[ch.schema_name] = writer.register_schema(ch.schema_name, encoding, data)
        ids.append(writer.register_channel(
            topic=ch.topic,
            message_encoding="json" if profile == "json" else "cdr",
            schema_id=schema_ids[ch.schema_name],
            metadata={"locodata.format.features": ",".join(ch.features)},
        ))
    return ids


def export_mcap(
    src: str | os.PathLike | Dataset,
    out: str | os.PathLike,
    *,
    profile: str = "json",
    overwrite: bool = False,
    chunk_size: int = CHUNK_SIZE,
) -> list[Path]:
    """Export every (selected) episode of ``src`` as ``out/episode_NNNNNN.mcap``."""
    if profile not in PROFILES:
        raise McapConversionError(
            f"unknown MCAP profile '{profile}' (choose one of: {', '.join(PROFILES)})"
        )
    require_mcap()
    ds = src if isinstance(src, Dataset) else open_dataset(src)
    if ds.num_episodes == 0:
        raise McapConversionError(f"{ds.uri}: the dataset has no episodes to export")
    out = Path(out)
    check_target(out, overwrite=overwrite)
    manifest = ds.manifest
    meta = dataset_record(manifest, profile=profile, export_id=uuid.uuid4().hex,
                          episodes=ds.num_episodes)
    names: list[str] = []
    with staged_output(out, overwrite=overwrite) as tmp:
        for rec, arrays in ds.iter_episodes():
            rec = {k: v for k, v in rec.items() if k not in ("shard", "row_offset")}
            rec["terminated"] = bool(arrays["terminated"][-1])
            name = episode_file_name(int(rec["episode_index"]))
            write_episode(
                tmp / name, profile=profile, fps=manifest.fps, features=manifest.features,
                spec=manifest.robots[rec["robot_id"]], record=rec, arrays=arrays,
                dataset_meta=meta, chunk_size=chunk_size,
            )
            names.append(name)
    return [out / n for n in names]
