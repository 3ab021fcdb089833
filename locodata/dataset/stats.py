"""Feature statistics (stats.json): mean/std/min/max/q01/q99, global and per robot.

Normalisation for cross-robot training uses the *global* entries only (per-robot statistics
would leak robot identity into the observation); per-robot entries are for inspection.
Quantiles are computed on a deterministic strided sample of at most ``QUANTILE_SAMPLE`` frames
per group; moments, min and max are exact.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import TYPE_CHECKING, Any

import numpy as np

from locodata.errors import SelectionError
from locodata.format.layouts import ROBOT_ENCODING, Layout, get_layout
from locodata.format.tables import arrow_to_numpy

if TYPE_CHECKING:
    from locodata.dataset.reader import Dataset

QUANTILE_SAMPLE = 50_000
STD_FLOOR = 1e-6
#: a feature whose std is at most this never varied in the data (its std was floored): it is
#: normalised to exactly 0 whatever its value (training saw only 0 there, so any other value
#: would reach a policy as ~1e6 x its offset)
CONSTANT_STD = 1.5 * STD_FLOOR


def inverse_std(std: np.ndarray) -> np.ndarray:
    """``1 / std`` as float32, 0 for inputs that never varied (std at most :data:`CONSTANT_STD`)."""
    std = np.asarray(std, np.float32)
    return np.where(std <= CONSTANT_STD, 0.0, 1.0 / std).astype(np.float32)


def normalize_observation(x: np.ndarray, mean: np.ndarray, std: np.ndarray) -> np.ndarray:
    """``(x - mean) / std`` as the loader and the deployed policy step see it: inputs that never
    varied in the data (std at most :data:`CONSTANT_STD`) are 0, whatever their value.

    Example:
        >>> normalize_observation(np.array([2.0, 5.0]), np.array([1.0, 0.1]),
        ...                       np.array([0.5, 1e-6])).tolist()
        [2.0, 0.0]
    """
    return ((np.asarray(x) - np.asarray(mean)) * inverse_std(std)).astype(np.float32)


class _Acc:
    def __init__(self, width: int, expected: int) -> None:
        self.n = 0
        self.sum = np.zeros(width)
        self.sumsq = np.zeros(width)
        self.min = np.full(width, np.inf)
        self.max = np.full(width, -np.inf)
        self.stride = max(1, -(-expected // QUANTILE_SAMPLE))  # at most QUANTILE_SAMPLE kept
        self.sample: list[np.ndarray] = []
        self._seen = 0

    def add(self, x: np.ndarray) -> None:
        if len(x) == 0:
            return
        x64 = x.astype(np.float64).reshape(len(x), -1)
        self.n += len(x64)
        self.sum += x64.sum(0)
        self.sumsq += np.square(x64).sum(0)
        self.min = np.minimum(self.min, x64.min(0))
        self.max = np.maximum(self.max, x64.max(0))
        first = (-self._seen) % self.stride
        self.sample.append(x64[first :: self.stride].astype(np.float32))
        self._seen += len(x64)

    def result(self) -> dict[str, Any]:
        mean = self.sum / max(self.n, 1)
        var = np.maximum(self.sumsq / max(self.n, 1) - mean**2, 0.0)
        sample = np.concatenate(self.sample) if self.sample else np.zeros((0, len(mean)))
        q = np.quantile(sample, [0.01, 0.99], axis=0) if len(sample) else np.zeros((2, len(mean)))
        return {
            "count": int(self.n),
            "mean": mean.tolist(),
            "std": np.sqrt(var).tolist(),
            "min": self.min.tolist() if self.n else [0.0] * len(mean),
            "max": self.max.tolist() if self.n else [0.0] * len(mean),
            "q01": q[0].tolist(),
            "q99": q[1].tolist(),
        }


def compute_stats(ds: Dataset) -> dict[str, Any]:
    """Compute stats.json for a dataset (or a selection of it), reading each shard once."""
    float_feats = [n for n, f in ds.features.items() if f.dtype in ("float32", "float64")]
    robots = sorted(set(ds.robot_ids.tolist()))
    lengths = ds.lengths
    per_robot_frames = {r: int(lengths[ds.robot_ids == r].sum()) for r in robots}
    total = int(lengths.sum())
    widths = {n: ds.features[n].width for n in float_feats}
    glob = {n: _Acc(widths[n], total) for n in float_feats}
    if len(robots) == 1:  # one robot: its statistics are the global ones, computed once
        per = {robots[0]: glob}
    else:
        per = {r: {n: _Acc(widths[n], per_robot_frames[r]) for n in float_feats}
               for r in robots}
    derived_names = ["joint_pos_rel"] if "joint_pos" in float_feats else []
    glob_derived = (
        {"joint_pos_rel": _Acc(widths.get("joint_pos", 12), total)} if derived_names else {}
    )
    enc_acc = _Acc(6, total)
    shards = ds.episodes["shard"].to_numpy()
    offsets = ds.episodes["row_offset"].to_numpy()
    for shard in np.unique(shards):
        rows = np.nonzero(shards == shard)[0]
        table = ds.shard_table(int(shard), float_feats)
        cols = {n: arrow_to_numpy(table[n], ds.features[n]) for n in float_feats}
        for r in rows:
            sl = slice(int(offsets[r]), int(offsets[r] + lengths[r]))
            rid = ds.robot_ids[r]
            spec = ds.robots[rid]
            for n in float_feats:
                glob[n].add(cols[n][sl])
                if per[rid] is not glob:
                    per[rid][n].add(cols[n][sl])
            if derived_names:
                rel = cols["joint_pos"][sl] - np.asarray(spec.default_joint_pos, np.float32)
                glob_derived["joint_pos_rel"].add(rel)
            enc_acc.add(np.repeat(np.asarray([spec.encoding()]), int(lengths[r]), axis=0))
        ds.release()
    return {
        "frames": total,
        "episodes": int(len(lengths)),
        "global": {n: a.result() for n, a in glob.items()},
        "per_robot": {r: {n: a.result() for n, a in per[r].items()} for r in robots},
        "derived": {
            **{n: a.result() for n, a in glob_derived.items()},
            ROBOT_ENCODING: enc_acc.result(),
        },
    }


def _section(stats: Mapping[str, Any], name: str) -> Mapping[str, Any]:
    section = stats.get(name, {}) if isinstance(stats, Mapping) else None
    if not isinstance(section, Mapping):
        raise SelectionError(f"stats: '{name}' is not an object (a damaged stats.json?)")
    return section


def layout_normalization(
    layout: str | Layout, stats: Mapping[str, Any]
) -> dict[str, tuple[np.ndarray, np.ndarray]]:
    """Per-term ``(mean, std)`` of a layout from the *global* stats (std floored at 1e-6).

    Lagged terms (``action@-1``) reuse their feature's statistics.
    """
    layout = get_layout(layout)
    out = {}
    for t in layout.terms:
        if t.feature == ROBOT_ENCODING:
            entry = _section(stats, "derived").get(ROBOT_ENCODING)
        elif t.relative_to_default:
            entry = _section(stats, "derived").get(f"{t.stored}_rel")
        else:
            entry = _section(stats, "global").get(t.stored)
        if entry is not None and not isinstance(entry, Mapping):
            raise SelectionError(f"stats: the entry for layout term '{t.label}' is not an object")
        if entry is None:
            raise SelectionError(f"stats have no entry for layout term '{t.label}'")
        try:
            mean = np.asarray(entry["mean"], np.float32)
            std = np.maximum(np.asarray(entry["std"], np.float32), STD_FLOOR)
        except (KeyError, TypeError, ValueError):
            raise SelectionError(f"stats: the entry for layout term '{t.label}' has no numeric"
                                 " mean/std (a damaged stats.json?)") from None
        if mean.ndim > 1 or mean.shape != std.shape or not (
            np.all(np.isfinite(mean)) and np.all(np.isfinite(std))
        ):
            raise SelectionError(f"stats: the entry for layout term '{t.label}' has malformed"
                                 " mean/std (a damaged stats.json?)")
        out[t.label] = (mean, std)
    return out
