"""Remote datasets: ``locodata.open("hf://datasets/ORG/NAME")``, ``s3://…`` or any fsspec URL.

The manifest and the episodes table are read first; a shard is fetched only when a selection
reads it, verified against the manifest's sha256 on arrival and kept in a local cache
(``$LOCODATA_CACHE`` or ``~/.cache/locodata``, one folder per dataset URL, files named by their
sha256), so the next open reads it from disk. The result is a normal :class:`Dataset`:
selections, loaders and stats work unchanged.

Example:
    >>> ds = locodata.open("s3://bucket/pool",                        # doctest: +SKIP
    ...                    storage_options={"endpoint_url": "http://127.0.0.1:9000"})
    >>> go1 = ds.select(robot="go1")                                  # doctest: +SKIP
    >>> batch = go1.loader(batch_size=8).sample()    # fetches go1's shards only  # doctest: +SKIP
"""

from __future__ import annotations

import hashlib
import json
import os
import posixpath
import tempfile
import threading
from collections.abc import Iterable, Mapping
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path
from typing import Any

import fsspec
import pyarrow as pa
import pyarrow.parquet as pq

from locodata.dataset.reader import Dataset
from locodata.errors import FormatError, MissingExtraError
from locodata.format.episodes import read_episodes_table
from locodata.format.files import MANIFEST_NAME, atomic_write_bytes
from locodata.format.manifest import parse_manifest
from locodata.format.models import Manifest, ShardInfo

CACHE_ENV = "LOCODATA_CACHE"
CHUNK_BYTES = 8 << 20
OBJECTS_DIR = "objects"

# fsspec protocols whose implementation lives in an optional package of the ``hub`` extra
_PROTOCOL_MODULES = {"hf": "huggingface_hub", "s3": "s3fs", "s3a": "s3fs"}


def scheme_of(uri: str) -> str:
    """The URL scheme (``"s3"`` for ``s3://bucket/key``; ``""`` for a plain path)."""
    return uri.split("://", 1)[0].lower() if "://" in uri else ""


def remote_fs(uri: str, storage_options: Mapping[str, Any] | None = None) -> tuple[Any, str]:
    """``(fs, root)`` for a URL, with a one-line error for a missing extra or unknown protocol.

    Args:
        uri: an fsspec URL such as ``s3://bucket/prefix`` or ``hf://datasets/ORG/NAME``.
        storage_options: keyword arguments for the filesystem, e.g. ``{"endpoint_url": …}``
            for S3-compatible stores (``AWS_ENDPOINT_URL`` in the environment works too).
    """

    scheme = scheme_of(uri)
    module = _PROTOCOL_MODULES.get(scheme)
    if module is not None:
        try:
            __import__(module)
        except ImportError:
            raise MissingExtraError("hub", module) from None
    try:
        fs, root = fsspec.core.url_to_fs(uri, **dict(storage_options or {}))
    except ImportError as exc:
        raise FormatError(
            f"{uri}: the filesystem for '{scheme}://' is not installed ({exc})"
        ) from None
    except ValueError as exc:
        raise FormatError(f"{uri}: cannot open this URL ({' '.join(str(exc).split())})") from None
    return fs, root.rstrip("/")


def default_cache_root() -> Path:
    """``$LOCODATA_CACHE``, else ``$XDG_CACHE_HOME/locodata``, else ``~/.cache/locodata``."""
    if os.environ.get(CACHE_ENV):
        return Path(os.environ[CACHE_ENV]).expanduser()
    base = os.environ.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache")
    return Path(base) / "locodata"


def cache_dir_for(uri: str, cache_dir: str | os.PathLike | None = None) -> Path:
    """The cache folder of one dataset URL: ``<cache root>/<sha256(uri)[:16]>``."""
    root = Path(cache_dir) if cache_dir is not None else default_cache_root()
    key = hashlib.sha256(uri.rstrip("/").encode()).hexdigest()[:16]
    return root / key


def fetch_verified(
    fs: Any, path: str, dest: Path, *, sha256: str, size: int | None, name: str
) -> Path:
    """Download ``path`` to ``dest`` only if its bytes hash to ``sha256``.

    The file is streamed into a temp file beside ``dest`` and renamed once verified, so a
    file present in the cache is always a verified one.

    Raises:
        FormatError: naming ``name`` when the remote file is missing, unreadable, or its size
            or sha256 differ from the manifest.
    """
    dest.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{dest.name}.", suffix=".tmp", dir=dest.parent)
    digest = hashlib.sha256()
    received = 0
    try:
        with os.fdopen(fd, "wb") as out:
            try:
                with fs.open(path, "rb") as src:
                    while block := src.read(CHUNK_BYTES):
                        digest.update(block)
                        out.write(block)
                        received += len(block)
            except FileNotFoundError:
                raise FormatError(
                    f"{name}: listed in the manifest but missing on the remote"
                ) from None
            except Exception as exc:  # any backend's I/O error (botocore's are not OSErrors)
                raise FormatError(f"{name}: cannot fetch ({_one_line(exc)})") from None
        if size is not None and received != size:
            raise FormatError(
                f"{name}: {received} bytes on the remote, the manifest says {size}"
                " (corrupted, truncated or modified since publishing)"
            )
        if digest.hexdigest() != sha256:
            raise FormatError(
                f"{name}: sha256 does not match the manifest (corrupted or modified on the remote)"
            )
        os.replace(tmp, dest)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise
    return dest


class RemoteShardLocator:
    """Fetches shards on first use into a content-addressed cache, verifying their sha256.

    Attributes:
        fetched: the remote paths downloaded by this locator, in order (a test hook and a
            way for users to see what a selection cost).
        cache_hits: how many shard reads were served from files already in the cache.
    """

    def __init__(
        self,
        uri: str,
        fs: Any,
        root: str,
        manifest: Manifest,
        cache: Path,
        storage_options: Mapping[str, Any] | None = None,
    ) -> None:
        self.uri = uri.rstrip("/")
        self.fs = fs
        self.root = root
        self.manifest = manifest
        self.cache = cache
        self.storage_options = dict(storage_options or {})
        self.fetched: list[str] = []
        self.cache_hits = 0
        self._lock = threading.Lock()
        self._source_fs: dict[int, tuple[Any, str, str]] = {}

    def _where(self, info: ShardInfo) -> tuple[Any, str, str]:
        """``(fs, remote path, display name)`` of a shard, following view sources."""
        if info.source is None:
            return self.fs, f"{self.root}/{info.path}", f"{self.uri}/{info.path}"
        if info.source not in self._source_fs:
            src = self.manifest.provenance.sources[info.source].uri
            url = self._source_url(src)
            fs, root = remote_fs(url, self.storage_options) if "://" in url else _local_fs(url)
            self._source_fs[info.source] = (fs, root, url.rstrip("/"))
        fs, root, url = self._source_fs[info.source]
        return fs, f"{root}/{info.path}", f"{url}/{info.path}"

    def _source_url(self, src: str) -> str:
        if "://" in src or os.path.isabs(src):
            return src
        scheme, rest = self.uri.split("://", 1)
        return f"{scheme}://{posixpath.normpath(posixpath.join(rest, src))}"

    def local_path(self, shard: int, info: ShardInfo) -> Path:
        """The verified cached copy of a shard, fetching it first if needed."""
        dest = self.cache / OBJECTS_DIR / f"{info.sha256}.parquet"
        if dest.exists() and dest.stat().st_size == info.bytes:
            with self._lock:
                self.cache_hits += 1
            return dest
        fs, path, name = self._where(info)
        fetch_verified(fs, path, dest, sha256=info.sha256, size=info.bytes, name=name)
        with self._lock:
            self.fetched.append(name)
        return dest

    def read(self, shard: int, info: ShardInfo) -> pa.Table:
        """The shard's table (the interface :class:`locodata.dataset.reader.Dataset` calls)."""
        return self.read_columns(shard, info, None)

    def read_columns(self, shard: int, info: ShardInfo, columns: list[str] | None) -> pa.Table:
        """Only ``columns`` of the shard (all when None), memory-mapped from the cached file.

        The whole shard is fetched (it is the unit the manifest's sha256 covers).
        """
        path = self.local_path(shard, info)
        try:
            return pq.ParquetFile(path, memory_map=True).read(columns=columns, use_threads=False)
        except (pa.ArrowException, OSError, ValueError) as exc:
            raise FormatError(
                f"{self.uri}/{info.path}: unreadable shard ({' '.join(str(exc).split())[:300]})"
            ) from None


def _local_fs(path: str) -> tuple[Any, str]:

    return fsspec.filesystem("file"), str(Path(path).resolve())


def _read_remote_bytes(fs: Any, path: str, name: str, what: str) -> bytes:
    try:
        return fs.cat_file(path)
    except FileNotFoundError:
        raise FormatError(f"{name}: {what}") from None
    except Exception as exc:  # any backend's I/O error (botocore's are not OSErrors)
        raise FormatError(f"{name}: cannot read ({_one_line(exc)})") from None


def _one_line(exc: BaseException) -> str:
    return f"{type(exc).__name__}: {' '.join(str(exc).split())}"[:400]


def open_remote(
    uri: str,
    *,
    cache_dir: str | os.PathLike | None = None,
    storage_options: Mapping[str, Any] | None = None,
):
    """Open a dataset at any fsspec URL, fetching shards lazily (see the module docstring).

    Args:
        uri: ``hf://datasets/ORG/NAME[@REV]``, ``s3://BUCKET/PREFIX``, ``gs://…``, ``http…``.
        cache_dir: root of the local cache (default ``$LOCODATA_CACHE`` or ``~/.cache/locodata``).
        storage_options: filesystem keyword arguments (credentials, ``endpoint_url`` …).

    Returns:
        A :class:`locodata.dataset.reader.Dataset` whose shard reads go through a
        :class:`RemoteShardLocator`.

    Raises:
        FormatError: no manifest at the URL (or a publish has not finished), or the episodes
            table or stats do not match the manifest.
    """


    uri = uri.rstrip("/")
    fs, root = remote_fs(uri, storage_options)
    fs.invalidate_cache()
    where = f"{uri}/{MANIFEST_NAME}"
    raw = _read_remote_bytes(
        fs, f"{root}/{MANIFEST_NAME}", where,
        "no locodata manifest here (not a dataset, or its publish is unfinished)",
    )
    manifest = parse_manifest(raw, where)
    cache = cache_dir_for(uri, cache_dir)
    atomic_write_bytes(cache / MANIFEST_NAME, raw)

    ep_info = manifest.episodes_file
    ep_local = _cached_object(fs, root, uri, cache, ep_info.path, ep_info.sha256, ep_info.bytes)
    episodes = read_episodes_table(fsspec.filesystem("file"), str(ep_local), manifest)

    locator = RemoteShardLocator(uri, fs, root, manifest, cache, storage_options)
    ds = Dataset(uri, fs, root, manifest, episodes, shard_locator=locator)
    if manifest.stats is not None:
        st = manifest.stats
        st_local = _cached_object(fs, root, uri, cache, st.path, st.sha256, None)
        try:
            ds.__dict__["stats"] = json.loads(st_local.read_bytes())
        except ValueError as exc:
            raise FormatError(f"{uri}/{st.path}: not valid JSON ({exc})") from None
    return ds


def _cached_object(
    fs: Any, root: str, uri: str, cache: Path, rel: str, sha256: str, size: int | None
) -> Path:
    dest = cache / OBJECTS_DIR / f"{sha256}{Path(rel).suffix}"
    if dest.exists():
        return dest
    return fetch_verified(fs, f"{root}/{rel}", dest, sha256=sha256, size=size, name=f"{uri}/{rel}")


def locator_of(ds) -> RemoteShardLocator | None:
    """The remote locator behind a dataset opened with :func:`open_remote` (None if local)."""
    loc = getattr(ds, "_shard_locator", None)
    return loc if isinstance(loc, RemoteShardLocator) else None


def prefetch(ds, *, max_workers: int = 4) -> list[int]:
    """Download (concurrently) every shard the selection ``ds`` needs; returns their indices.

    Useful before training on a remote selection; a no-op for local datasets.

    Example:
        >>> prefetch(locodata.open("hf://datasets/ORG/NAME").select(robot="go1"))  # doctest: +SKIP
        [0, 3]
    """
    loc = locator_of(ds)
    shards = sorted({int(s) for s in ds.episodes["shard"].to_pylist()})
    if loc is None or not shards:
        return shards
    infos: Iterable[tuple[int, ShardInfo]] = [(i, ds.manifest.shards[i]) for i in shards]
    with ThreadPoolExecutor(max_workers=max(1, max_workers)) as pool:
        list(pool.map(lambda item: loc.local_path(*item), infos))
    return shards
