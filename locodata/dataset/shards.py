"""Reading frame rows out of shards: the direct shard locator (local files memory-mapped, a
view's shards from its sources) and copying runs of rows into caller-owned arrays."""

from __future__ import annotations

import os
from collections.abc import Sequence
from typing import TYPE_CHECKING, Any

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq

from locodata.errors import FormatError
from locodata.format.files import MANIFEST_NAME, is_local_fs, sha256_bytes, split_uri
from locodata.format.manifest import parse_manifest
from locodata.format.models import FeatureSpec
from locodata.format.tables import arrow_to_numpy

if TYPE_CHECKING:
    from locodata.dataset.reader import Dataset


def merge_runs(
    src: np.ndarray, dst: np.ndarray, length: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Merge row runs ``(src, dst, length)`` that continue each other in both source and
    destination into maximal runs (a whole dataset read in order becomes one run per shard)."""
    if len(src) > 1:
        cont = (src[1:] == src[:-1] + length[:-1]) & (dst[1:] == dst[:-1] + length[:-1])
        heads = np.concatenate([[0], np.flatnonzero(~cont) + 1])
        return src[heads], dst[heads], np.add.reduceat(length, heads)
    return src, dst, length


def copy_runs(
    column: pa.ChunkedArray | pa.Array,
    spec: FeatureSpec,
    src: np.ndarray,
    dst: np.ndarray,
    length: np.ndarray,
    target: np.ndarray,
) -> None:
    """``target[dst:dst+n] = column[src:src+n]`` for every run, chunk by chunk, zero-copy reads."""
    chunks = column.chunks if isinstance(column, pa.ChunkedArray) else [column]
    chunks = [c for c in chunks if len(c)]
    bounds = np.zeros(len(chunks) + 1, np.int64)
    np.cumsum([len(c) for c in chunks], out=bounds[1:])
    views: dict[int, np.ndarray] = {}
    for s, d, n in zip(src.tolist(), dst.tolist(), length.tolist(), strict=False):
        k = int(np.searchsorted(bounds, s, side="right")) - 1
        while n > 0:
            if k not in views:
                views[k] = arrow_to_numpy(chunks[k], spec)
            lo = s - int(bounds[k])
            take = min(n, int(bounds[k + 1]) - s)
            target[d : d + take] = views[k][lo : lo + take]
            s, d, n, k = s + take, d + take, n - take, k + 1


class DirectShardLocator:
    """Reads shards straight from the dataset (or its sources, for views)."""

    def __init__(self, ds: Dataset) -> None:
        self.ds = ds
        self._source_roots: dict[int, tuple[Any, str]] = {}

    def path(self, info) -> tuple[Any, str]:
        if info.source is None:
            return self.ds.fs, f"{self.ds.root}/{info.path}"
        if info.source not in self._source_roots:
            src = self.ds.manifest.provenance.sources[info.source]
            fs, root = resolve_source(self.ds.root, src.uri)
            check_source_unchanged(fs, root, src.uri, src.manifest_sha256, where=self.ds.uri)
            self._source_roots[info.source] = (fs, root)
        fs, root = self._source_roots[info.source]
        return fs, f"{root}/{info.path}"

    def read(self, shard: int, info) -> pa.Table:
        return self.read_columns(shard, info, None)

    def read_columns(self, shard: int, info, columns: Sequence[str] | None) -> pa.Table:
        """The shard's table, only ``columns`` (all when None); local files memory-mapped."""
        fs, path = self.path(info)
        try:  # ParquetFile, not read_table: that would load pyarrow.dataset (~50 MB resident)
            if is_local_fs(fs):
                parquet = pq.ParquetFile(path, memory_map=True)
                return parquet.read(columns=columns, use_threads=False)
            with fs.open(path, "rb") as f:
                return pq.ParquetFile(f).read(columns=columns, use_threads=False)
        except FileNotFoundError:
            if info.source is None and self._replaced_since_open(info):
                raise FormatError(f"{path}: a writer compacted the dataset after it was opened"
                                  " (its shards were merged); open it again") from None
            raise FormatError(f"{path}: shard listed in the manifest is missing") from None
        except (pa.ArrowException, OSError, KeyError, ValueError) as exc:  # incl. bad UTF-8
            first = (str(exc).strip().splitlines() or [type(exc).__name__])[0]
            raise FormatError(f"{path}: unreadable shard ({first})") from None

    def _replaced_since_open(self, info) -> bool:
        """True when the manifest on disk no longer lists ``info`` (a writer compacted)."""
        try:
            with self.ds.fs.open(f"{self.ds.root}/{MANIFEST_NAME}", "rb") as f:
                current = parse_manifest(f.read(), MANIFEST_NAME)
        except (OSError, FormatError):
            return False
        return info.path not in {s.path for s in current.shards if s.source is None}


def check_source_unchanged(fs: Any, root: str, uri: str, sha256: str, *, where: str) -> None:
    """Refuse a view source whose manifest no longer has the hash recorded at composition."""
    try:
        with fs.open(f"{root}/{MANIFEST_NAME}", "rb") as f:
            data = f.read()
    except (FileNotFoundError, OSError):
        raise FormatError(f"{where}: source {uri} is unreachable (no manifest there)") from None
    if sha256_bytes(data) != sha256:
        raise FormatError(
            f"{where}: source {uri} has changed since this view was composed (manifest hash"
            " mismatch); compose again or use --materialize"
        )


def resolve_source(view_root: str, uri: str) -> tuple[Any, str]:
    """A view's source URI: absolute/URL as is, relative paths against the view's folder."""
    if "://" in uri or os.path.isabs(uri):
        return split_uri(uri)
    return split_uri(os.path.normpath(os.path.join(view_root, uri)))
