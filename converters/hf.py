"""Hugging Face ``datasets`` views of a locodata dataset.

locodata's frame shards are plain parquet with fixed-size list columns, so
``datasets.load_dataset("parquet", data_files=shard_files(ds))`` reads them directly; their
features are :func:`hf_features` of the manifest (plus the shard bookkeeping columns).
:func:`to_hf_dataset` builds an in-memory ``datasets.Dataset`` of the (selected) frames with each
frame's ``robot_id`` and, optionally, an observation layout vector.

Example:
    >>> import locodata
    >>> hf = to_hf_dataset("pool/")                          # doctest: +SKIP
    >>> hf.features["joint_pos"]                                     # doctest: +SKIP
    List(Value('float32'), length=12)
    >>> import datasets                                              # doctest: +SKIP
    >>> raw = datasets.load_dataset("parquet", data_files=shard_files("pool/"), split="train")
"""

from __future__ import annotations

import os
from collections.abc import Mapping
from typing import Any

import numpy as np
import pyarrow as pa

from locodata.dataset.opener import open_dataset
from locodata.dataset.reader import Dataset
from locodata.dataset.shards import resolve_source as _resolve_source
from locodata.errors import SelectionError, require
from locodata.format.features import FRAME_COLUMNS
from locodata.format.layouts import Layout, get_layout
from locodata.format.models import FeatureSpec, Manifest
from locodata.format.tables import arrow_to_numpy

ROBOT_COLUMN = "robot_id"
OBS_COLUMN = "observation"


def _datasets():
    return require("datasets", "lerobot")


def hf_feature(spec: FeatureSpec) -> Any:
    """The ``datasets`` feature type of one locodata feature (vectors are fixed-length lists)."""
    datasets = _datasets()
    value = datasets.Value(spec.dtype)
    return datasets.List(value, length=spec.shape[0]) if spec.shape else value


def hf_features(
    features: Mapping[str, FeatureSpec] | Manifest, *, frame_columns: bool = True
) -> Any:
    """``datasets.Features`` of locodata frames, in shard column order.

    Args:
        features: a manifest or its feature table.
        frame_columns: include episode_index, frame_index, timestamp, terminated, truncated.
    """
    datasets = _datasets()
    table = features.features if isinstance(features, Manifest) else features
    specs = {**(FRAME_COLUMNS if frame_columns else {}), **table}
    return datasets.Features({name: hf_feature(spec) for name, spec in specs.items()})


def shard_files(ds_or_path: Dataset | str | os.PathLike) -> list[str]:
    """Paths or URLs of the shards holding the dataset's frames (for ``load_dataset``)."""
    ds = ds_or_path if isinstance(ds_or_path, Dataset) else open_dataset(ds_or_path)
    used = sorted(set(ds.episodes["shard"].to_pylist()))
    out = []
    for i in used:
        info = ds.manifest.shards[i]
        if info.source is None:
            root = ds.root
        else:
            source = ds.manifest.provenance.sources[info.source]  # type: ignore[union-attr]
            _, root = _resolve_source(ds.root, source.uri)
        out.append(
            f"{root}/{info.path}" if "://" not in ds.uri else f"{ds.uri.rstrip('/')}/{info.path}"
        )
    return out


def to_hf_dataset(
    ds_or_path: Dataset | str | os.PathLike,
    *,
    layout: str | Layout | None = None,
    robot_column: bool = True,
) -> Any:
    """A ``datasets.Dataset`` of every selected frame (in episodes-table order).

    Args:
        ds_or_path: an opened dataset / selection, or a path or URL.
        layout: also add an ``observation`` column with this layout (e.g. ``"groq57"``).
        robot_column: add a ``robot_id`` string column.

    Returns:
        ``datasets.Dataset`` with the frame columns, every feature, and the extra columns.
    """
    datasets = _datasets()
    from datasets.table import InMemoryTable  # noqa: PLC0415 - datasets (the lerobot extra)

    ds = ds_or_path if isinstance(ds_or_path, Dataset) else open_dataset(ds_or_path)
    if ds.num_episodes == 0:
        raise SelectionError(f"{ds.uri}: the selection has no episodes")
    names = list(FRAME_COLUMNS) + list(ds.features)
    specs = {**FRAME_COLUMNS, **ds.features}
    pieces = []
    shards = ds.episodes["shard"].to_numpy()
    offsets = ds.episodes["row_offset"].to_numpy()
    lengths = ds.lengths
    run_start = 0
    while run_start < len(shards):
        run_end = run_start + 1
        while (
            run_end < len(shards)
            and shards[run_end] == shards[run_start]
            and (offsets[run_end] == offsets[run_end - 1] + lengths[run_end - 1])
        ):
            run_end += 1
        table = ds.shard_table(int(shards[run_start]), names)
        pieces.append(
            table.slice(
                int(offsets[run_start]),
                int(offsets[run_end - 1] + lengths[run_end - 1] - offsets[run_start]),
            )
        )
        run_start = run_end
    table = pa.concat_tables(pieces).replace_schema_metadata(None)
    ds.release()
    features = {name: hf_feature(specs[name]) for name in names}
    if robot_column:
        robots = np.repeat(np.asarray(ds.robot_ids, dtype=object), lengths)
        table = table.append_column(ROBOT_COLUMN, pa.array(robots.tolist(), pa.string()))
        features[ROBOT_COLUMN] = datasets.Value("string")
    if layout is not None:
        lay = get_layout(layout)
        obs = _layout_column(ds, lay, table)
        table = table.append_column(
            OBS_COLUMN, pa.FixedSizeListArray.from_arrays(pa.array(obs.reshape(-1)), obs.shape[1])
        )
        features[OBS_COLUMN] = datasets.List(datasets.Value("float32"), length=obs.shape[1])
    info = datasets.DatasetInfo(
        description=ds.manifest.description,
        features=datasets.Features(features),
        license=ds.manifest.license,
    )
    return datasets.Dataset(InMemoryTable(table), info=info)


def _layout_column(ds: Dataset, layout: Layout, table: pa.Table) -> np.ndarray:

    layout.widths(ds.features)
    cols = {n: arrow_to_numpy(table[n], ds.features[n]) for n in layout.features}
    frame = table["frame_index"].to_numpy()
    robot_list = sorted(set(ds.robot_ids.tolist()))
    robot_rows = np.repeat(np.array([robot_list.index(r) for r in ds.robot_ids]), ds.lengths)
    return layout.compute(
        cols,
        np.arange(len(table)),
        frame,
        robot_rows,
        [ds.robots[r] for r in robot_list],
        ds.features,
    )
