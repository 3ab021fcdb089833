"""The checks :class:`locodata.DatasetWriter` applies to incoming episodes: metadata the
episodes table can store, and frame values that survive the cast to the feature's dtype."""

from __future__ import annotations

import json
from typing import Any

import numpy as np

from locodata.errors import WriterError


def check_episode_fields(skill: Any, expert: Any, seed: Any, perturbation: Any,
                          extra: Any) -> None:
    """Refuse episode metadata the episodes table cannot store, naming the field."""
    if skill is not None and not isinstance(skill, str):
        raise WriterError(f"begin_episode: skill must be a string, got {type(skill).__name__}")
    if not isinstance(expert, str):
        raise WriterError(f"begin_episode: expert must be a string, got {type(expert).__name__}")
    if seed is not None and (isinstance(seed, bool) or not isinstance(seed, int | np.integer)
                             or not -(2**63) <= int(seed) < 2**63):
        raise WriterError(f"begin_episode: seed must be a 64-bit integer or None, got {seed!r:.40}")
    for name, value in (("perturbation", perturbation), ("extra", extra)):
        if value is None:
            continue
        try:
            if not isinstance(value, dict):
                raise TypeError
            json.dumps(value)
        except (TypeError, ValueError, RecursionError):
            raise WriterError(f"begin_episode: {name} must be a JSON object") from None


def cast_checked(arr: np.ndarray, dtype: np.dtype, name: str, first_step: int) -> np.ndarray:
    """Cast ``[T, ...]`` values to the feature's dtype, refusing non-finite floats and values
    the cast would change (fractions or out-of-range numbers into ints, overflow to inf)."""
    with np.errstate(over="ignore", invalid="ignore"):
        out = np.ascontiguousarray(arr, dtype=dtype)
        if dtype.kind == "f":
            bad = ~np.isfinite(out)
        elif dtype.kind in "iu":
            bad = out != arr
        else:
            return out
    if bad.any():
        where = tuple(int(i) for i in np.argwhere(bad)[0])
        value = arr[where]
        if dtype.kind in "iu":
            problem = f"is not representable as {dtype}"
        else:
            problem = "is not finite" if not np.isfinite(value) else f"overflows {dtype}"
        elem = f" element {where[1]}" if len(where) > 1 else ""
        raise WriterError(
            f"feature '{name}' at step {first_step + where[0]}{elem}: value {value} {problem}"
        )
    return out
