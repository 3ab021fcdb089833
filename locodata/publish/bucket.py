"""Publishing to a folder or any fsspec URL (``file://``, ``s3://``, ``gs://`` …).

Files are uploaded one by one; a journal ``.locodata-publish.json`` at the target records the
sha256 of every file uploaded so far (how a re-run knows what is already there) and is removed
once the manifest is written.
"""

from __future__ import annotations

import contextlib
import hashlib
import json
import os
from collections.abc import Mapping
from pathlib import Path
from typing import Any

from locodata.dataset.remote import remote_fs
from locodata.errors import LocoDataError
from locodata.format.files import DATA_DIR, MANIFEST_NAME, is_local_fs, sha256_bytes
from locodata.format.manifest import parse_manifest
from locodata.publish.target import PublishError, PublishFile, PublishOptions, PublishResult

JOURNAL_NAME = ".locodata-publish.json"
#: Where an update moves the target's old manifest before overwriting any of its files, so a
#: reader never opens the old manifest over half-replaced files (removed once the new is in).
RETIRED_NAME = ".locodata-retired.json"


def fsspec_target(files: list[PublishFile], root: Path, uri: str,
                  options: PublishOptions) -> PublishResult:
    """The :class:`~locodata.publish.target.PublishTarget` of fsspec URLs."""
    return publish_fsspec(files, uri, storage_options=options.storage_options,
                          verify=options.verify)


def publish_fsspec(
    files: list[PublishFile],
    uri: str,
    *,
    storage_options: Mapping[str, Any] | None = None,
    verify: bool = False,
) -> PublishResult:
    """Upload ``files`` (manifest last) to an fsspec URL, skipping what is already there."""
    fs, root = remote_fs(uri, storage_options)
    result = PublishResult(uri=uri)
    try:
        _sync(fs, root, files, verify, result)
    except LocoDataError:
        raise
    except Exception as exc:  # any backend's I/O error (botocore's are not OSErrors)
        raise PublishError(f"{uri}: upload failed ({type(exc).__name__}: "
                           f"{' '.join(str(exc).split())[:300]}); re-run to resume, files"
                           " already uploaded are skipped") from None
    return result


def _sync(fs: Any, root: str, files: list[PublishFile], verify: bool,
          result: PublishResult) -> None:
    fs.invalidate_cache()
    fs.makedirs(root, exist_ok=True)
    known = _known_at_target(fs, root)
    journal = {k: v for k, v in known.items() if k != MANIFEST_NAME}
    *body, manifest_file = files
    # files of the current version that this one replaces go last, after its manifest is
    # retired: until then the old version stays readable, afterwards the target is "absent"
    replaced = {f.path for f in body if f.path in known and known[f.path] != f.sha256}
    body = [f for f in body if f.path not in replaced] + [f for f in body if f.path in replaced]
    for f in body:
        target = f"{root}/{f.path}"
        if _already_there(fs, target, f, known, verify):
            result.skipped.append(f.path)
            continue
        if f.path in replaced and MANIFEST_NAME in known:
            _write_bytes(fs, f"{root}/{RETIRED_NAME}", fs.cat_file(f"{root}/{MANIFEST_NAME}"))
            fs.rm_file(f"{root}/{MANIFEST_NAME}")
            known.pop(MANIFEST_NAME)
        _upload(fs, f, target)
        journal[f.path] = f.sha256
        _write_bytes(fs, f"{root}/{JOURNAL_NAME}", json.dumps(journal).encode())
        result.uploaded.append(f.path)
        result.uploaded_bytes += f.size
    if _already_there(fs, f"{root}/{MANIFEST_NAME}", manifest_file, known, verify):
        result.skipped.append(MANIFEST_NAME)
    else:
        _upload(fs, manifest_file, f"{root}/{MANIFEST_NAME}")
        result.uploaded.append(MANIFEST_NAME)
        result.uploaded_bytes += manifest_file.size
    keep = {f.path for f in files}
    fs.invalidate_cache()
    stale, foreign = _stale_paths(fs, root, known, keep)
    for path in stale:
        fs.rm_file(f"{root}/{path}")
        result.deleted.append(path)
    if foreign:
        result.warnings.append(
            f"{root}/{DATA_DIR}: left {len(foreign)} parquet file(s) that are not part of this"
            f" dataset and were not put there by locodata (e.g. {foreign[0]});"
            " datasets.load_dataset would read them too")
    for name in (RETIRED_NAME, JOURNAL_NAME):
        with contextlib.suppress(FileNotFoundError):
            fs.rm_file(f"{root}/{name}")


def _known_at_target(fs: Any, root: str) -> dict[str, str]:
    """sha256 of files at the target, as its manifest and an unfinished publish's journal say."""
    known: dict[str, str] = {}
    for name in (RETIRED_NAME, MANIFEST_NAME):  # a retired manifest: an update was interrupted
        try:
            raw = fs.cat_file(f"{root}/{name}")
            m = parse_manifest(raw, f"{root}/{name}")
        except (FileNotFoundError, LocoDataError):
            continue
        if name == MANIFEST_NAME:
            known[MANIFEST_NAME] = sha256_bytes(raw)
        known.update({s.path: s.sha256 for s in m.shards if s.source is None})
        known[m.episodes_file.path] = m.episodes_file.sha256
        if m.stats is not None:
            known[m.stats.path] = m.stats.sha256
    try:
        journal = json.loads(fs.cat_file(f"{root}/{JOURNAL_NAME}"))
        if isinstance(journal, dict):
            known.update({str(k): str(v) for k, v in journal.items()})
    except (FileNotFoundError, ValueError):
        pass
    return known


def _already_there(
    fs: Any, target: str, f: PublishFile, known: Mapping[str, str], verify: bool
) -> bool:
    try:
        size = fs.info(target)["size"]
    except FileNotFoundError:
        return False
    if size != f.size:
        return False
    if f.data is not None:  # small in-memory files (card, manifest): compare the bytes
        return sha256_bytes(fs.cat_file(target)) == f.sha256
    if verify:
        return _remote_sha256(fs, target) == f.sha256
    return known.get(f.path) == f.sha256


def _remote_sha256(fs: Any, target: str, chunk: int = 8 << 20) -> str:
    digest = hashlib.sha256()
    with fs.open(target, "rb") as src:
        while block := src.read(chunk):
            digest.update(block)
    return digest.hexdigest()


def _upload(fs: Any, f: PublishFile, target: str) -> None:
    if f.data is not None:
        _write_bytes(fs, target, f.data)
    elif is_local_fs(fs):
        tmp = _tmp_name(target)
        fs.makedirs(os.path.dirname(target), exist_ok=True)
        fs.put_file(str(f.local), tmp)
        fs.mv(tmp, target)
    else:
        fs.put_file(str(f.local), target)
    fs.invalidate_cache()
    try:
        size = fs.info(target)["size"]
    except FileNotFoundError:
        size = -1
    if size != f.size:
        raise PublishError(f"{target}: upload ended with {size} bytes, expected {f.size}")


def _write_bytes(fs: Any, target: str, data: bytes) -> None:
    """Write small files whole; on a local target via temp + rename so it is atomic."""
    if is_local_fs(fs):
        tmp = _tmp_name(target)
        fs.makedirs(os.path.dirname(target), exist_ok=True)
        fs.pipe_file(tmp, data)
        fs.mv(tmp, target)
    else:
        fs.pipe_file(target, data)


def _tmp_name(target: str) -> str:
    head, tail = os.path.split(target)
    return f"{head}/.{tail}.{hashlib.sha256(os.urandom(8)).hexdigest()[:8]}.tmp"


def _stale_paths(
    fs: Any, root: str, known: Mapping[str, str], keep: set[str]
) -> tuple[list[str], list[str]]:
    """``(stale, foreign)``: files of an earlier publish that the new manifest no longer lists
    (deleted), and other ``data/*.parquet`` files (only deleted when the target already was a
    locodata dataset, i.e. had a manifest or a publish journal; else reported and left alone).
    """
    stale = {p for p in known if p not in keep and p != JOURNAL_NAME}
    try:
        found = fs.find(f"{root}/{DATA_DIR}")
    except FileNotFoundError:
        found = []
    prefix = f"{root}/"
    foreign = []
    for full in found:
        rel = full[len(prefix):] if full.startswith(prefix) else full
        if rel.endswith(".parquet") and rel not in keep and rel not in stale:
            (stale.add(rel) if known else foreign.append(rel))
    return sorted(p for p in stale if fs.exists(f"{root}/{p}")), sorted(foreign)
