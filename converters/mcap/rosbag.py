"""Read a rosbag2-style MCAP recording through a :class:`TopicMapping` and resample it.

Every mapped topic is read in file order (CDR via mcap-ros2-support, or JSON), its time stamps
must strictly increase, its values are extracted (dotted field paths, joint reordering by name,
unit scale, transforms), and then each feature is resampled onto the control-rate grid that
covers the time where every mapped topic has data: linear interpolation for continuous signals,
sample-and-hold for commands and actions.
"""

from __future__ import annotations

import json
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from locodata.converters.mcap.common import McapConversionError, one_line, reading
from locodata.converters.mcap.mapping import JOINT_FEATURES, FieldMap, TopicMapping
from locodata.format.features import OPTIONAL_FEATURES, REQUIRED_FEATURES

ENCODINGS = ("cdr", "json")


@dataclass
class Recording:
    """One bag resampled to the control rate."""

    path: Path
    start_ns: int
    arrays: dict[str, np.ndarray]

    @property
    def length(self) -> int:
        return len(self.arrays["joint_pos"])


class _JsonDecoderFactory:
    def decoder_for(self, message_encoding: str, schema: Any) -> Callable[[bytes], Any] | None:
        return json.loads if message_encoding == "json" else None


def _get(obj: Any, name: str) -> Any:
    if isinstance(obj, dict):
        return obj[name]
    if isinstance(obj, list | tuple) and name.isdigit():
        return obj[int(name)]
    return getattr(obj, name)


def _resolve(msg: Any, path: str) -> tuple[Any, Any]:
    """``(parent, value)`` of a dotted path (``linear.x``, ``transforms.0.transform``)."""
    parent, value = None, msg
    for part in path.split("."):
        parent, value = value, _get(value, part)
    return parent, value


def _numbers(value: Any) -> list[float]:
    """A message value as numbers; geometry objects as x,y,z and quaternions as w,x,y,z."""
    if isinstance(value, bool | int | float | np.number):
        return [float(value)]
    if isinstance(value, str | bytes):
        raise TypeError("a string is not numeric")
    if _has(value, "x"):
        keys = ("w", "x", "y", "z") if _has(value, "w") else ("x", "y", "z")
        return [float(_get(value, k)) for k in keys]
    return [float(v) for v in value]


def _has(obj: Any, name: str) -> bool:
    return name in obj if isinstance(obj, dict) else hasattr(obj, name)


def _command_fields(msg: Any) -> list[str]:
    if _has(msg, "twist"):
        return ["twist.linear.x", "twist.linear.y", "twist.angular.z"]
    return ["linear.x", "linear.y", "angular.z"]


class _Extractor:
    """Pulls one feature's raw row out of each message of its topic."""

    def __init__(self, fm: FieldMap, mapping: TopicMapping, path: Path) -> None:
        self.fm = fm
        self.path = path
        self.width = {**REQUIRED_FEATURES, **OPTIONAL_FEATURES}[fm.feature].width
        self.joint_names = fm.joints or mapping.joint_names
        self.is_joint = fm.feature in JOINT_FEATURES
        self._order: dict[tuple[str, ...], list[int]] = {}
        self.rows: list[list[float]] = []

    def _reorder(self, parent: Any, values: list[float]) -> list[float]:
        if self.fm.indices is not None:
            if max(self.fm.indices) >= len(values) or min(self.fm.indices) < -len(values):
                raise McapConversionError(
                    f"{self.path}: topic '{self.fm.topic}': {self.fm.feature} has "
                    f"{len(values)} values, its indices go up to {max(self.fm.indices)}"
                )
            return [values[i] for i in self.fm.indices]
        names = _get(parent, "name") if parent is not None and _has(parent, "name") else None
        if not self.is_joint or not names:
            return values
        key = tuple(names)
        order = self._order.get(key)
        if order is None:
            missing = [n for n in self.joint_names if n not in key]
            if missing:
                raise McapConversionError(
                    f"{self.path}: topic '{self.fm.topic}': joint(s) {missing} not in the "
                    f"message's names {list(key)} (set joint_names in the mapping)"
                )
            order = [key.index(n) for n in self.joint_names]
            self._order[key] = order
        if len(values) != len(key):
            raise McapConversionError(
                f"{self.path}: topic '{self.fm.topic}': {len(values)} values for "
                f"{len(key)} joint names"
            )
        return [values[i] for i in order]

    def add(self, msg: Any, index: int) -> None:
        fields = self.fm.fields or _command_fields(msg)
        row: list[float] = []
        try:
            for f in fields:
                parent, value = _resolve(msg, f)
                vals = _numbers(value)
                if len(fields) == 1:
                    vals = self._reorder(parent, vals)
                row.extend(vals)
        except McapConversionError:
            raise
        except (KeyError, AttributeError, IndexError, TypeError, ValueError) as exc:
            raise McapConversionError(
                f"{self.path}: topic '{self.fm.topic}' message {index}: field "
                f"{fields if len(fields) > 1 else fields[0]!r} for {self.fm.feature} not found "
                f"({one_line(exc)})"
            ) from None
        want = 4 if self.fm.transform == "quat_to_gravity" else self.width
        if len(row) != want:
            raise McapConversionError(
                f"{self.path}: topic '{self.fm.topic}' message {index}: {self.fm.feature} "
                f"has {len(row)} values, expected {want}"
            )
        self.rows.append(row)


def _stamp_ns(msg: Any, path: Path, topic: str) -> int:
    try:
        stamp = _get(_get(msg, "header"), "stamp")
        return int(_get(stamp, "sec")) * 1_000_000_000 + int(
            _get(stamp, "nanosec") if _has(stamp, "nanosec") else _get(stamp, "nsec"))
    except (KeyError, AttributeError, TypeError) as exc:
        raise McapConversionError(
            f"{path}: topic '{topic}': header has no valid stamp ({one_line(exc)})"
        ) from None


def _apply_transform(fm: FieldMap, values: np.ndarray, mapping: TopicMapping) -> np.ndarray:
    values = values * fm.scale
    if fm.transform == "quat_to_gravity":
        w, x, y, z = (values[:, i] for i in range(4))
        norm = np.sqrt(w * w + x * x + y * y + z * z)
        norm[norm == 0] = 1.0
        w, x, y, z = w / norm, x / norm, y / norm, z / norm
        return -np.stack([2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)], 1)
    if fm.transform == "accel_to_gravity":
        norm = np.linalg.norm(values, axis=1, keepdims=True)
        norm[norm == 0] = 1.0
        return -values / norm
    if fm.transform == "joint_target":
        robot = mapping.robot
        return (values - np.asarray(robot.default_joint_pos)[None, :]) / robot.action_scale
    return values


def _read_topics(path: Path, mapping: TopicMapping) -> tuple[dict[str, np.ndarray],
                                                               dict[str, _Extractor]]:
    from mcap.reader import make_reader  # noqa: PLC0415 - mcap (the mcap extra)
    from mcap_ros2.decoder import DecoderFactory  # noqa: PLC0415

    topics = mapping.topics
    extractors = {fm.feature: _Extractor(fm, mapping, path) for fms in topics.values()
                  for fm in fms}
    times: dict[str, list[int]] = {t: [] for t in topics}
    with reading(path), open(path, "rb") as f:
        reader = make_reader(f, validate_crcs=True,
                             decoder_factories=[DecoderFactory(), _JsonDecoderFactory()])
        summary = reader.get_summary()
        if summary is not None:
            channels = {c.topic: c for c in summary.channels.values()}
            for topic, fms in topics.items():
                if topic not in channels:
                    raise McapConversionError(
                        f"{path}: topic '{topic}' (mapped to "
                        f"{', '.join(fm.feature for fm in fms)}) is not in the file "
                        f"(topics: {', '.join(sorted(channels)) or 'none'})"
                    )
                enc = channels[topic].message_encoding
                if enc not in ENCODINGS:
                    raise McapConversionError(
                        f"{path}: topic '{topic}' uses message encoding '{enc}' "
                        f"(supported: {', '.join(ENCODINGS)})"
                    )
                schema = summary.schemas.get(channels[topic].schema_id)
                if enc == "cdr" and (schema is None or schema.encoding != "ros2msg"):
                    found = schema.encoding if schema is not None else "none"
                    raise McapConversionError(
                        f"{path}: topic '{topic}' has a '{found}' schema; CDR topics need a "
                        "'ros2msg' message definition (IDL schemas are not supported)"
                    )
        for _, channel, message, decoded in reader.iter_decoded_messages(
            topics=list(topics), log_time_order=False
        ):
            topic = channel.topic
            use_header = mapping.time == "header" and _has(decoded, "header")
            t = _stamp_ns(decoded, path, topic) if use_header else message.log_time
            seen = times[topic]
            if seen and t <= seen[-1]:
                what = "goes backwards" if t < seen[-1] else "repeats"
                raise McapConversionError(
                    f"{path}: topic '{topic}': time {what} at message {len(seen)} "
                    f"({seen[-1]} -> {t} ns; time must strictly increase)"
                )
            for fm in topics[topic]:
                extractors[fm.feature].add(decoded, len(seen))
            seen.append(t)
    for topic, seen in times.items():
        if not seen:
            raise McapConversionError(f"{path}: topic '{topic}' has no messages")
    return {t: np.asarray(v, np.int64) for t, v in times.items()}, extractors


def _check_gaps(path: Path, topic: str, t: np.ndarray, lo: int, hi: int, max_gap: float) -> None:
    inside = t[(t >= lo) & (t <= hi)]
    if len(inside) < 2:
        return
    gaps = np.diff(inside)
    worst = int(np.argmax(gaps))
    if gaps[worst] > max_gap * 1e9:
        raise McapConversionError(
            f"{path}: topic '{topic}' has a {gaps[worst] / 1e9:.3f} s gap at "
            f"{(inside[worst] - lo) / 1e9:.3f} s (max_gap {max_gap} s)"
        )


def resample(path: Path, mapping: TopicMapping, fps: float) -> Recording:
    """Read ``path`` through ``mapping`` and resample every feature to ``fps``."""
    times, extractors = _read_topics(path, mapping)
    streams = {f: mapping.features[f] for f in extractors}
    starts = [int(times[fm.topic][0]) for fm in streams.values()]
    ends = [int(times[fm.topic][-1]) for fm in streams.values() if fm.resample == "linear"]
    lo = max(starts)
    hi = min(ends) if ends else max(int(times[fm.topic][-1]) for fm in streams.values())
    n = int(np.floor((hi - lo) * fps / 1e9 + 1e-6)) + 1 if hi >= lo else 0
    if n < 2:
        raise McapConversionError(
            f"{path}: the mapped topics overlap for {(max(hi - lo, 0)) / 1e9:.3f} s, "
            f"less than two frames at {fps} Hz"
        )
    grid = lo + np.round(np.arange(n) * (1e9 / fps)).astype(np.int64)
    arrays: dict[str, np.ndarray] = {}
    for feature, fm in mapping.features.items():
        if fm.constant is not None:
            arrays[feature] = np.tile(np.asarray(fm.constant, np.float64), (n, 1))
            continue
        t = times[fm.topic]
        raw = _apply_transform(fm, np.asarray(extractors[feature].rows, np.float64), mapping)
        if feature == "base_quat":
            raw = _continuous_quat(raw)
        if fm.resample == "hold":
            idx = np.searchsorted(t, grid, side="right") - 1
            values = raw[idx]
        else:
            _check_gaps(path, fm.topic, t, lo, hi, mapping.max_gap)
            tf = (t - lo).astype(np.float64)
            gf = (grid - lo).astype(np.float64)
            values = np.stack([np.interp(gf, tf, raw[:, j]) for j in range(raw.shape[1])], 1)
        unit = fm.transform in ("quat_to_gravity", "accel_to_gravity") or feature == "base_quat"
        if unit and fm.resample == "linear":  # interpolated unit vectors come out short
            norm = np.linalg.norm(values, axis=1, keepdims=True)
            values = values / np.where(norm == 0, 1.0, norm)
        bad = ~np.isfinite(values)
        if bad.any():
            frame = int(np.argwhere(bad)[0][0])
            raise McapConversionError(
                f"{path}: {feature} from topic '{fm.topic}' is not finite at frame {frame}"
            )
        arrays[feature] = values.astype(np.float32)
    return Recording(path, lo, arrays)


def _continuous_quat(q: np.ndarray) -> np.ndarray:
    """Flip quaternion signs so consecutive samples lie in the same hemisphere."""
    out = q.copy()
    for i in range(1, len(out)):
        if float(np.dot(out[i], out[i - 1])) < 0:
            out[i] = -out[i]
    return out


def describe(recordings: Sequence[Recording]) -> dict[str, Any]:
    """A small JSON-able summary (files and lengths) for provenance."""
    return {"files": [r.path.name for r in recordings],
            "frames": [r.length for r in recordings]}
