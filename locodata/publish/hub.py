"""The Hugging Face hub side of :func:`locodata.publish` (``hf://datasets/ORG/NAME``).

Kept thin on purpose: the repository listing becomes :class:`RemoteEntry` records, a pure
function plans the commit operations from them (tested offline), and the upload itself is one
``HfApi.create_commit`` — or ``HfApi.upload_large_folder`` for the data of a big dataset followed
by a last commit with the card and the manifest. ``huggingface_hub`` is imported inside functions.
"""

from __future__ import annotations

import hashlib
import os
import shutil
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from locodata.errors import require
from locodata.format.files import CARD_NAME, DATA_DIR, MANIFEST_NAME
from locodata.format.manifest import load_manifest
from locodata.publish.target import (
    LARGE_FOLDER_BYTES,
    LARGE_FOLDER_FILES,
    PublishError,
    PublishFile,
    PublishOptions,
    PublishResult,
)
from locodata.version import __version__

STAGING_DIR = ".locodata-hub-upload"


@dataclass(frozen=True)
class HubTarget:
    """A parsed ``hf://datasets/ORG/NAME[@REVISION][/SUBDIR]``."""

    repo_id: str
    revision: str | None = None
    path_in_repo: str = ""

    def join(self, rel: str) -> str:
        return f"{self.path_in_repo}/{rel}" if self.path_in_repo else rel


@dataclass(frozen=True)
class RemoteEntry:
    """A file already in the repository: size, LFS sha256 (None for plain git files), blob id."""

    size: int
    sha256: str | None
    blob_id: str


def parse_hf_uri(uri: str) -> HubTarget:
    """Parse a hub dataset URL.

    Example:
        >>> parse_hf_uri("hf://datasets/org/pool@v1/robots")
        HubTarget(repo_id='org/pool', revision='v1', path_in_repo='robots')
    """
    prefix = "hf://datasets/"
    if not uri.startswith(prefix):
        raise PublishError(f"{uri}: a hub target must look like hf://datasets/ORG/NAME")
    parts = [p for p in uri[len(prefix):].split("/") if p]
    if len(parts) < 2:
        raise PublishError(f"{uri}: a hub target must look like hf://datasets/ORG/NAME")
    name, sep, revision = parts[1].partition("@")
    if not name or (sep and not revision):
        raise PublishError(f"{uri}: empty repository name or revision")
    return HubTarget(f"{parts[0]}/{name}", revision or None, "/".join(parts[2:]))


def git_blob_sha1(data: bytes) -> str:
    """The git object id of a file's bytes (how the hub names non-LFS files)."""
    return hashlib.sha1(b"blob %d\0" % len(data) + data).hexdigest()


def entry_from_repo_file(repo_file: Any) -> RemoteEntry:
    """A :class:`RemoteEntry` from a ``huggingface_hub.hf_api.RepoFile``."""
    lfs = getattr(repo_file, "lfs", None)
    return RemoteEntry(size=int(repo_file.size), sha256=lfs.sha256 if lfs else None,
                       blob_id=str(repo_file.blob_id))


def is_same(entry: RemoteEntry | None, f: PublishFile) -> bool:
    """True when the repository already holds exactly the bytes of ``f``."""
    if entry is None or entry.size != f.size:
        return False
    if entry.sha256 is not None:
        return entry.sha256 == f.sha256
    return entry.blob_id == git_blob_sha1(f.read())


def plan_hub_operations(
    files: list[PublishFile], remote: Mapping[str, RemoteEntry], target: HubTarget
) -> tuple[list[Any], PublishResult]:
    """The commit operations that bring the repository to ``files``; the manifest goes last.

    ``remote`` maps paths relative to ``target.path_in_repo`` to what is there now. Files
    already there are skipped; ``data/*.parquet`` files the new manifest does not list are
    deleted (``datasets`` would otherwise read them through the card's ``configs``).
    """
    hf = require("huggingface_hub", "hub")
    result = PublishResult(uri=f"hf://datasets/{target.repo_id}")
    adds, last = [], []
    for f in files:
        if is_same(remote.get(f.path), f):
            result.skipped.append(f.path)
            continue
        op = hf.CommitOperationAdd(path_in_repo=target.join(f.path),
                                   path_or_fileobj=f.data if f.data is not None else str(f.local))
        (last if f.path == MANIFEST_NAME else adds).append(op)
        result.uploaded.append(f.path)
        result.uploaded_bytes += f.size
    keep = {f.path for f in files}
    deletes = []
    for path in sorted(remote):
        if path.startswith(f"{DATA_DIR}/") and path.endswith(".parquet") and path not in keep:
            deletes.append(hf.CommitOperationDelete(path_in_repo=target.join(path)))
            result.deleted.append(path)
    return adds + deletes + last, result


def list_remote(api: Any, target: HubTarget) -> dict[str, RemoteEntry]:
    """Files in the repository under ``target.path_in_repo`` (empty for a new repo/revision)."""
    hf = require("huggingface_hub", "hub")
    from huggingface_hub.hf_api import RepoFile  # noqa: PLC0415 - huggingface_hub (the hub extra)

    try:
        tree = api.list_repo_tree(target.repo_id, path_in_repo=target.path_in_repo or None,
                                  recursive=True, repo_type="dataset", revision=target.revision)
        items = list(tree)
    except (hf.errors.RevisionNotFoundError, hf.errors.EntryNotFoundError):
        return {}
    cut = len(target.path_in_repo) + 1 if target.path_in_repo else 0
    return {item.path[cut:]: entry_from_repo_file(item) for item in items
            if isinstance(item, RepoFile)}


def hub_target(files: list[PublishFile], root: Path, uri: str,
               options: PublishOptions) -> PublishResult:
    """The :class:`~locodata.publish.target.PublishTarget` of ``hf://`` URLs."""
    return publish_hub(files, root, uri, private=options.private, message=options.message,
                       large_folder=options.large_folder, token=options.token)


def publish_hub(
    files: list[PublishFile],
    root: Path,
    uri: str,
    *,
    private: bool = False,
    message: str | None = None,
    large_folder: bool | None = None,
    token: str | None = None,
) -> PublishResult:
    """Publish ``files`` (from the local dataset ``root``) to a hub dataset repository."""
    hf = require("huggingface_hub", "hub")
    target = parse_hf_uri(uri)
    api = hf.HfApi(token=token)
    try:
        api.create_repo(target.repo_id, repo_type="dataset", private=private, exist_ok=True)
        ops, result = plan_hub_operations(files, list_remote(api, target), target)
        result.uri = uri
        if not ops:
            return result
        title = message or _default_message(root)
        data_paths = [f.path for f in files if f.path in result.uploaded
                      and f.path not in (MANIFEST_NAME, CARD_NAME)]
        total = sum(f.size for f in files if f.path in data_paths)
        large = large_folder if large_folder is not None else (
            total > LARGE_FOLDER_BYTES or len(data_paths) > LARGE_FOLDER_FILES)
        if large and data_paths:
            _upload_data_large(api, target, root, data_paths, private)
            uploaded = {target.join(p) for p in data_paths}
            ops = [op for op in ops if getattr(op, "path_in_repo", None) not in uploaded
                   or isinstance(op, hf.CommitOperationDelete)]
        info = api.create_commit(target.repo_id, operations=ops, commit_message=title,
                                 repo_type="dataset", revision=target.revision)
        result.commit = getattr(info, "oid", None) or str(info)
        return result
    except (hf.errors.HfHubHTTPError, OSError, ValueError) as exc:
        raise PublishError(f"{uri}: hub upload failed ({' '.join(str(exc).split())[:300]})"
                           " — re-run to resume; files already there are skipped") from None


def _upload_data_large(api: Any, target: HubTarget, root: Path, paths: list[str],
                       private: bool) -> None:
    """``upload_large_folder`` of the data files (staged as hard links, manifest excluded)."""
    if target.path_in_repo:
        raise PublishError(f"hf://datasets/{target.repo_id}/{target.path_in_repo}: a large-folder"
                           " upload writes to the repository root; drop the subfolder or pass"
                           " large_folder=False")
    staging = root / STAGING_DIR
    wanted = set(paths)
    if (staging / DATA_DIR).exists():  # left by an interrupted run: drop what is not wanted now
        for old in (staging / DATA_DIR).rglob("*"):
            if old.is_file() and old.relative_to(staging).as_posix() not in wanted:
                old.unlink()
    for rel in paths:
        dest = staging / rel
        dest.parent.mkdir(parents=True, exist_ok=True)
        dest.unlink(missing_ok=True)
        try:
            os.link(root / rel, dest)
        except OSError:
            shutil.copy2(root / rel, dest)
    api.upload_large_folder(target.repo_id, staging, repo_type="dataset",
                            revision=target.revision, private=private, print_report=False)
    shutil.rmtree(staging, ignore_errors=True)


def _default_message(root: Path) -> str:

    m = load_manifest(root / MANIFEST_NAME)
    return (f"Publish {m.name}: {m.counts.episodes} episodes, {m.counts.frames} frames"
            f" (locodata {__version__})")
