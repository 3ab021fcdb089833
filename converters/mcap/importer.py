"""MCAP → locodata for files written by :func:`locodata.converters.mcap.convert.to_mcap` (lossless).

The channel plan is rebuilt from the file's own metadata (features, robot, profile), every
carried feature is decoded from its channel, placed by the message sequence number
(= frame_index) and cast back to the stored dtype. float32 values survive bit-exactly: the ros2
profile carries them as float64, the json profile as 9-significant-digit decimals (see
:mod:`.mcap_json`).
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from pydantic import BaseModel, ConfigDict, Field, ValidationError, field_validator

from locodata.converters.mcap.common import (
    EXPORT_FORMAT,
    META_DATASET,
    META_EPISODE,
    META_ROBOT,
    McapConversionError,
    one_line,
    reading,
)
from locodata.converters.mcap.plan import channel_plan
from locodata.errors import LocoDataError
from locodata.format.features import FRAME_COLUMNS, REQUIRED_FEATURES
from locodata.format.models import FeatureSpec, Provenance, RobotSpec, Role


class _DatasetManifest(BaseModel):
    """The manifest fields an import relies on (the record holds more)."""

    model_config = ConfigDict(extra="allow")
    name: str
    created: str
    fps: float = Field(gt=0, allow_inf_nan=False)
    features: dict[str, FeatureSpec]
    roles: dict[str, Role] | None = None
    setting: str | None = None
    robots: dict[str, RobotSpec]
    provenance: Provenance | None = None
    description: str = ""
    license: str = "CC-BY-4.0"
    extra: dict[str, Any] = Field(default_factory=dict)

    @field_validator("features")
    @classmethod
    def _format_features(cls, v: dict[str, FeatureSpec]) -> dict[str, FeatureSpec]:

        for name, want in REQUIRED_FEATURES.items():
            have = v.get(name)
            if have is None or (have.dtype, have.shape) != (want.dtype, want.shape):
                raise ValueError(f"required feature '{name}' is missing or misshaped")
        for name in v:
            if name in FRAME_COLUMNS or not name.isidentifier():
                raise ValueError(f"'{name}' cannot be a feature name")
        return v


class _EpisodeRecord(BaseModel):
    """The episode record fields an import relies on."""

    model_config = ConfigDict(extra="allow")
    episode_index: int = Field(ge=0)
    robot_id: str
    terrain: str
    skill: str
    expert: str
    command: list[float] = Field(min_length=3, max_length=3)
    seed: int | None
    perturbation: dict[str, Any]
    extra: dict[str, Any]
    success: bool
    termination: str
    length: int = Field(gt=0)
    terminated: bool | None = None

    @field_validator("command")
    @classmethod
    def _finite(cls, v: list[float]) -> list[float]:
        if not all(math.isfinite(x) for x in v):
            raise ValueError("command must be 3 finite numbers")
        return v


@dataclass
class EpisodeFile:
    """The metadata of one exported episode file (read without touching the messages)."""

    path: Path
    dataset: dict[str, Any]
    robot: RobotSpec
    record: dict[str, Any]

    @property
    def manifest(self) -> dict[str, Any]:
        return self.dataset["manifest"]

    @property
    def export_id(self) -> str:
        return str(self.dataset["export"]["id"])

    @property
    def profile(self) -> str:
        return str(self.dataset["export"]["profile"])

    @property
    def features(self) -> dict[str, FeatureSpec]:
        return {k: FeatureSpec.model_validate(v) for k, v in self.manifest["features"].items()}


def read_metadata(path: Path) -> dict[str, dict[str, str]]:
    """All metadata records of an MCAP file by name (reads the summary; fails if truncated)."""
    from mcap.reader import make_reader  # noqa: PLC0415 - mcap (the mcap extra)

    with reading(path), open(path, "rb") as f:
        reader = make_reader(f, validate_crcs=True)
        reader.get_summary()
        return {m.name: dict(m.metadata) for m in reader.iter_metadata()}


def is_locodata_export(metadata: dict[str, dict[str, str]]) -> bool:
    """True when the metadata records mark a locodata export."""
    rec = metadata.get(META_EPISODE)
    return rec is not None and rec.get("format") == EXPORT_FORMAT


def _record(path: Path, metadata: dict[str, dict[str, str]], name: str) -> Any:
    rec = metadata.get(name)
    if rec is None:
        raise McapConversionError(f"{path}: metadata record '{name}' is missing")
    try:
        return json.loads(rec["json"])
    except (KeyError, ValueError, RecursionError) as exc:
        raise McapConversionError(
            f"{path}: metadata record '{name}' is not valid ({one_line(exc)})"
        ) from None


def open_episode_file(path: Path, metadata: dict[str, dict[str, str]]) -> EpisodeFile:
    """Parse and check the three locodata metadata records of an exported file."""
    dataset = _record(path, metadata, META_DATASET)
    robot_obj = _record(path, metadata, META_ROBOT)
    record = _record(path, metadata, META_EPISODE)
    try:
        robot = RobotSpec.model_validate(robot_obj)
        manifest = dataset["manifest"]
        _ = dataset["export"]["id"], dataset["export"]["profile"]
        for k in ("fps", "features", "robots", "name"):
            manifest[k]  # noqa: B018 - presence check
        length = int(record["length"])
        if length <= 0:
            raise ValueError("episode length must be positive")
    except Exception as exc:  # noqa: BLE001 - pydantic/KeyError/TypeError all mean "bad record"
        raise McapConversionError(
            f"{path}: locodata metadata is not valid ({one_line(exc)})"
        ) from None
    try:
        _DatasetManifest.model_validate(manifest)
        _EpisodeRecord.model_validate(record)
    except ValidationError as exc:
        err = exc.errors()[0]
        loc = ".".join(str(p) for p in err["loc"])
        raise McapConversionError(
            f"{path}: locodata metadata field '{loc}': {err['msg']}"
        ) from None
    ep = EpisodeFile(path, dataset, robot, record)
    if ep.profile not in ("json", "ros2"):
        raise McapConversionError(f"{path}: unknown export profile '{ep.profile}'")
    return ep


def read_episode(ep: EpisodeFile) -> dict[str, np.ndarray]:
    """Decode every feature of an exported episode file to ``[L, width]`` (``[L]``) arrays."""
    from mcap.reader import make_reader  # noqa: PLC0415 - mcap (the mcap extra)

    path = ep.path
    length = int(ep.record["length"])
    features = ep.features
    plan = [ch for ch in channel_plan(ep.profile, features, ep.robot) if ch.features]
    by_topic = {ch.topic: ch for ch in plan}
    counts = dict.fromkeys(by_topic, 0)
    with reading(path), open(path, "rb") as f:
        reader = make_reader(f, validate_crcs=True)
        summary = reader.get_summary()
        if summary is not None:
            _check_channels(path, summary, by_topic, length)
        payloads: dict[str, list[bytes | None]] = {t: [None] * length for t in by_topic}
        for _, channel, message in reader.iter_messages(topics=list(by_topic),
                                                        log_time_order=False):
            slots = payloads[channel.topic]
            seq = message.sequence
            if not 0 <= seq < length or slots[seq] is not None:
                raise McapConversionError(
                    f"{path}: channel '{channel.topic}' has a message with sequence {seq} "
                    f"(duplicate or outside 0..{length - 1})"
                )
            slots[seq] = message.data
            counts[channel.topic] += 1
    arrays: dict[str, np.ndarray] = {}
    for topic, ch in by_topic.items():
        if counts[topic] != length:
            raise McapConversionError(
                f"{path}: channel '{topic}' has {counts[topic]} messages, the episode has "
                f"{length} frames"
            )
        try:
            decoded = ch.decode(payloads[topic])  # type: ignore[arg-type]
        except LocoDataError:
            raise
        except Exception as exc:  # noqa: BLE001 - a malformed payload, whatever the decoder says
            raise McapConversionError(
                f"{path}: channel '{topic}' cannot be decoded ({one_line(exc)})"
            ) from None
        for name, values in decoded.items():
            arrays[name] = _as_feature(path, topic, name, values, features[name], length)
    return arrays


def _check_channels(path: Path, summary: Any, by_topic: dict[str, Any], length: int) -> None:
    """Every planned channel is present, has the planned schema and one message per frame."""
    present = {c.topic: c for c in summary.channels.values()}
    stats = summary.statistics
    for topic, ch in by_topic.items():
        if topic not in present:
            raise McapConversionError(
                f"{path}: channel '{topic}' ({', '.join(ch.features)}) is missing"
            )
        schema = summary.schemas.get(present[topic].schema_id)
        if schema is not None and schema.name != ch.schema_name:
            raise McapConversionError(
                f"{path}: channel '{topic}' has schema '{schema.name}', expected "
                f"'{ch.schema_name}'"
            )
        count = stats.channel_message_counts.get(present[topic].id) if stats else None
        if count is not None and count != length:
            raise McapConversionError(
                f"{path}: channel '{topic}' has {count} messages, the episode has {length} frames"
            )


def _as_feature(
    path: Path, topic: str, name: str, values: np.ndarray, spec: FeatureSpec, length: int
) -> np.ndarray:
    want = (length, spec.width)
    if values.shape != want:
        raise McapConversionError(
            f"{path}: channel '{topic}' gives {name} shape {values.shape[1:]} per frame, "
            f"expected ({spec.width},)"
        )
    out = values.astype(np.dtype(spec.dtype))
    return out if spec.shape else out.reshape(length)

