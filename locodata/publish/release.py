"""Publishing a dataset to the Hugging Face hub, an S3 bucket, or any fsspec folder.

``publish(ds, uri)`` uploads the shards, the episodes table, stats.json and a freshly rendered
dataset card (README.md, whose YAML front matter lets ``datasets.load_dataset`` read the
frames), and writes the manifest ``locodata.json`` last: a reader (which always starts from the
manifest) never sees a half-published dataset. It is idempotent and resumable: a file whose
sha256 is already at the target is skipped, so re-running an interrupted publish uploads only
what is missing.

- ``hf://datasets/ORG/NAME[@REVISION][/SUBDIR]``: one commit through ``HfApi.create_commit``
  (``CommitOperationAdd`` for the files that differ, ``CommitOperationDelete`` for stale
  shards); with ``large_folder=True`` the data goes up with ``HfApi.upload_large_folder`` first
  and the card and manifest follow in a last commit.
- ``s3://BUCKET/PREFIX``, ``file:///PATH`` and other fsspec URLs: files are uploaded one by one;
  a journal ``.locodata-publish.json`` at the target records the sha256 of every file uploaded
  so far (how a re-run knows what is already there) and is removed once the manifest is written.

A dataset that fails :func:`locodata.validate` is refused. Views (composed datasets whose shards
live in their sources) and selections are materialised into self-contained shards first.

Example:
    >>> locodata.publish("pool/", "s3://bucket/pool",                        # doctest: +SKIP
    ...                  storage_options={"endpoint_url": "http://127.0.0.1:9000"})
    PublishResult(uri='s3://bucket/pool', uploaded=11, skipped=0, deleted=0)
"""

from __future__ import annotations

import contextlib
import hashlib
import json
import os
import shutil
import tempfile
from collections.abc import Iterator, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from locodata.errors import LocoDataError
from locodata.format.files import (
    CARD_NAME,
    DATA_DIR,
    MANIFEST_NAME,
    is_local,
    is_local_fs,
    local_path,
    sha256_bytes,
    sha256_file,
)
from locodata.format.models import Manifest

JOURNAL_NAME = ".locodata-publish.json"
#: Where an update moves the target's old manifest before overwriting any of its files, so a
#: reader never opens the old manifest over half-replaced files (removed once the new is in).
RETIRED_NAME = ".locodata-retired.json"
LARGE_FOLDER_BYTES = 20 * 1024**3
LARGE_FOLDER_FILES = 2000


class PublishError(LocoDataError):
    """A dataset cannot be published (invalid, unsupported target, failed upload)."""


@dataclass(frozen=True)
class PublishFile:
    """One file to publish: its path at the target, integrity data and where its bytes are."""

    path: str
    sha256: str
    size: int
    local: Path | None = None
    data: bytes | None = None

    def read(self) -> bytes:
        return self.data if self.data is not None else Path(self.local).read_bytes()


@dataclass
class PublishResult:
    """What a publish did. ``uploaded``/``skipped``/``deleted`` are target-relative paths."""

    uri: str
    uploaded: list[str] = field(default_factory=list)
    skipped: list[str] = field(default_factory=list)
    deleted: list[str] = field(default_factory=list)
    materialized: bool = False
    commit: str | None = None
    warnings: list[str] = field(default_factory=list)
    uploaded_bytes: int = 0

    def __repr__(self) -> str:
        return (f"PublishResult(uri={self.uri!r}, uploaded={len(self.uploaded)},"
                f" skipped={len(self.skipped)}, deleted={len(self.deleted)})")

    def to_dict(self) -> dict[str, Any]:
        return {"uri": self.uri, "uploaded": self.uploaded, "skipped": self.skipped,
                "deleted": self.deleted, "uploaded_bytes": self.uploaded_bytes,
                "materialized": self.materialized, "commit": self.commit,
                "warnings": self.warnings}


def publish(
    ds: Any,
    uri: str,
    *,
    private: bool = False,
    message: str | None = None,
    storage_options: Mapping[str, Any] | None = None,
    large_folder: bool | None = None,
    token: str | None = None,
    verify: bool = False,
) -> PublishResult:
    """Publish a dataset (a :class:`~locodata.dataset.reader.Dataset`, a folder or a URL) to
    ``uri``.

    Args:
        ds: the dataset; a selection or a view is materialised into self-contained shards.
        uri: ``hf://datasets/ORG/NAME``, ``s3://BUCKET/PREFIX``, ``file:///PATH`` or any
            fsspec URL.
        private: create the hub repository as private (hub only).
        message: the commit message (hub only).
        storage_options: filesystem keyword arguments (e.g. ``endpoint_url``, ``key``).
        large_folder: use ``upload_large_folder`` for the data (hub only); default: when the
            data exceeds 20 GiB or 2000 files.
        token: a hub token (default: the logged-in one / ``HF_TOKEN``).
        verify: fsspec targets: re-hash files already at the target instead of trusting the
            target's manifest and journal (catches files damaged in place at the same size).

    Raises:
        PublishError: the dataset fails validation (naming the problems), or the target is
            not supported.
    """
    with prepared_source(ds) as (root, manifest, materialized, warnings):
        files = publish_files(root, manifest)
        if uri.startswith("hf://"):
            from locodata.publish.hub import publish_hub

            result = publish_hub(files, root, uri, private=private, message=message,
                                 large_folder=large_folder, token=token)
        else:
            result = publish_fsspec(files, uri, storage_options=storage_options, verify=verify)
        result.materialized = materialized
        result.warnings = warnings + result.warnings
        return result


# ------------------------------------------------------------------------------- source side
@contextlib.contextmanager
def prepared_source(ds: Any) -> Iterator[tuple[Path, Manifest, bool, list[str]]]:
    """Yield ``(local root, manifest, materialized, warnings)`` of a publishable copy of ``ds``.

    A whole local dataset is used in place; a view, a selection or a remote dataset is written
    into a temporary self-contained dataset (removed afterwards). Either is validated first.
    """
    from locodata.dataset.reader import Dataset, load_manifest, open_dataset

    if not isinstance(ds, Dataset):
        text = os.fspath(ds)
        if is_local(text):
            root = local_path(text).resolve()
            manifest = load_manifest(root / MANIFEST_NAME)
            if not manifest.is_view:
                yield root, manifest, False, check_publishable(root, str(ds))
                return
        ds = open_dataset(text)
    whole = len(ds.episodes) == ds.manifest.counts.episodes
    if is_local(ds.uri) and whole and not ds.manifest.is_view:
        root = local_path(ds.uri).resolve()
        yield root, load_manifest(root / MANIFEST_NAME), False, check_publishable(root, ds.uri)
        return
    if is_local(ds.uri):
        check_publishable(local_path(ds.uri).resolve(), ds.uri)
    tmp = Path(tempfile.mkdtemp(prefix="locodata-publish-"))
    try:
        out = tmp / "dataset"
        if whole and not ds.manifest.is_view:
            manifest = mirror_remote(ds, out)
            yield out, manifest, False, check_publishable(out, ds.uri)
        else:
            manifest = materialize(ds, out)
            yield out, manifest, True, check_publishable(out, f"{ds.uri} (materialised)")
    finally:
        shutil.rmtree(tmp, ignore_errors=True)


def check_publishable(root: Path, label: str) -> list[str]:
    """Validate ``root``; raise :class:`PublishError` listing the errors, return the warnings."""
    from locodata.dataset.validate import validate

    problems = validate(root)
    errors = [str(p) for p in problems if p.severity == "error"]
    if errors:
        shown = "; ".join(errors[:5]) + (f"; and {len(errors) - 5} more" if len(errors) > 5 else "")
        raise PublishError(f"{label}: refusing to publish, validate found {len(errors)} error(s):"
                           f" {shown} (see `locodata validate {label}`)")
    return [str(p) for p in problems]


def materialize(ds: Any, out: Path) -> Manifest:
    """Write the selected episodes of ``ds`` (a view, a selection, a remote dataset) as a new,
    self-contained dataset at ``out``; episodes keep their order, get indices 0..N-1, and the
    robot table, roles, setting and metadata carry over. Provenance names ``ds`` as the source.
    """
    from locodata.dataset.reader import load_manifest
    from locodata.dataset.writer import DatasetWriter, write_manifest
    from locodata.format.card import render_card
    from locodata.format.files import atomic_write_bytes
    from locodata.format.models import Provenance, SourceRef

    m = ds.manifest
    source_sha = sha256_bytes(ds.fs.cat_file(f"{ds.root}/{MANIFEST_NAME}"))
    provenance = Provenance(
        sources=[SourceRef(uri=ds.uri, manifest_sha256=source_sha)],
        tool="locodata publish (materialised)",
        parameters={
            "episodes": [int(i) for i in ds.episode_indices],
            "source_provenance": m.provenance.model_dump(mode="json") if m.provenance else None,
        },
        simulator=m.provenance.simulator if m.provenance else None,
    )
    features = list(m.features)
    with DatasetWriter(out, fps=m.fps, robots=list(m.robots.values()), features=dict(m.features),
                       name=m.name, description=m.description, license=m.license,
                       mode="create", commit_every=64, provenance=provenance, extra=m.extra) as w:
        last_shard = None
        for rec in ds.episode_rows():
            if last_shard is not None and rec["shard"] != last_shard:
                ds.release()
            last_shard = rec["shard"]
            arrays = ds.episode(rec["episode_index"], features)
            w.begin_episode(robot_id=rec["robot_id"], terrain=rec["terrain"], skill=rec["skill"],
                            expert=rec["expert"], command=rec["command"], seed=rec["seed"],
                            perturbation=rec["perturbation"], extra=rec["extra"])
            w.add_steps(**arrays)
            w.end_episode(success=bool(rec["success"]), termination=rec["termination"])
    ds.release()
    manifest = load_manifest(out / MANIFEST_NAME)
    if m.roles or m.setting:
        manifest = manifest.model_copy(update={"roles": m.roles, "setting": m.setting})
        write_manifest(out, manifest)
        import pyarrow.parquet as pq

        episodes = pq.read_table(out / manifest.episodes_file.path)
        atomic_write_bytes(out / CARD_NAME, render_card(manifest, episodes).encode())
    return manifest


def mirror_remote(ds: Any, out: Path) -> Manifest:
    """Copy a whole remote dataset byte for byte into ``out`` (every file sha256-verified)."""
    from locodata.dataset.reader import load_manifest
    from locodata.dataset.remote import fetch_verified, locator_of, prefetch
    from locodata.format.files import atomic_write_bytes

    loc = locator_of(ds)
    if loc is None:
        raise PublishError(f"{ds.uri}: not a remote dataset")
    m = ds.manifest
    prefetch(ds)
    for i, info in enumerate(m.shards):
        dest = out / info.path
        dest.parent.mkdir(parents=True, exist_ok=True)
        shutil.copyfile(loc.local_path(i, info), dest)
    extra = [(m.episodes_file.path, m.episodes_file.sha256)]
    if m.stats is not None:
        extra.append((m.stats.path, m.stats.sha256))
    for rel, sha in extra:
        fetch_verified(ds.fs, f"{ds.root}/{rel}", out / rel, sha256=sha, size=None,
                       name=f"{ds.uri}/{rel}")
    atomic_write_bytes(out / MANIFEST_NAME, ds.fs.cat_file(f"{ds.root}/{MANIFEST_NAME}"))
    return load_manifest(out / MANIFEST_NAME)


def publish_files(root: Path, manifest: Manifest) -> list[PublishFile]:
    """The files of a published dataset in upload order, the manifest last.

    The card is rendered from the manifest now (not copied), so its front matter is current.
    """
    import pyarrow.parquet as pq

    from locodata.format.card import render_card

    files = [PublishFile(s.path, s.sha256, s.bytes, local=root / s.path) for s in manifest.shards]
    ep = manifest.episodes_file
    files.append(PublishFile(ep.path, ep.sha256, ep.bytes, local=root / ep.path))
    if manifest.stats is not None:
        st = manifest.stats
        files.append(PublishFile(st.path, st.sha256, (root / st.path).stat().st_size,
                                 local=root / st.path))
    for f in files[len(manifest.shards):]:  # shards were hashed by validate
        if sha256_file(f.local) != f.sha256:
            raise PublishError(
                f"{root / f.path}: does not match the manifest's sha256, so it cannot be"
                " published as is; reopen the dataset with DatasetWriter(path, mode='append')"
                " and close it to rewrite it"
            )
    card = render_card(manifest, pq.read_table(root / ep.path)).encode()
    files.append(PublishFile(CARD_NAME, sha256_bytes(card), len(card), data=card))
    raw = (root / MANIFEST_NAME).read_bytes()
    files.append(PublishFile(MANIFEST_NAME, sha256_bytes(raw), len(raw), data=raw))
    return files


# ------------------------------------------------------------------------------ fsspec target
def publish_fsspec(
    files: list[PublishFile],
    uri: str,
    *,
    storage_options: Mapping[str, Any] | None = None,
    verify: bool = False,
) -> PublishResult:
    """Upload ``files`` (manifest last) to an fsspec URL, skipping what is already there."""
    from locodata.dataset.remote import remote_fs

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
    from locodata.dataset.reader import parse_manifest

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
