"""Publishing a dataset to the Hugging Face hub, an S3 bucket, or any fsspec folder.

``publish(ds, uri)`` uploads the shards, the episodes table, stats.json and a freshly rendered
dataset card (README.md, whose YAML front matter lets ``datasets.load_dataset`` read the
frames), and writes the manifest ``locodata.json`` last: a reader (which always starts from the
manifest) never sees a half-published dataset. It is idempotent and resumable: a file whose
sha256 is already at the target is skipped, so re-running an interrupted publish uploads only
what is missing.

Where the files go is the target's business (:mod:`locodata.publish.target`):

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
import os
import shutil
import tempfile
from collections.abc import Iterator, Mapping
from pathlib import Path
from typing import Any

import pyarrow.parquet as pq

from locodata.dataset.opener import open_dataset
from locodata.dataset.reader import Dataset, manifest_sha256
from locodata.dataset.remote import fetch_verified, locator_of, prefetch
from locodata.dataset.validate import validate
from locodata.dataset.writer import DatasetWriter
from locodata.format.card import render_card
from locodata.format.files import (
    CARD_NAME,
    MANIFEST_NAME,
    atomic_write_bytes,
    is_local,
    local_path,
    sha256_bytes,
    sha256_file,
)
from locodata.format.manifest import load_manifest
from locodata.format.models import Manifest, Provenance, SourceRef
from locodata.publish.target import (
    PublishError,
    PublishFile,
    PublishOptions,
    PublishResult,
    target_for,
)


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
    options = PublishOptions(private=private, message=message, storage_options=storage_options,
                             large_folder=large_folder, token=token, verify=verify)
    with prepared_source(ds) as (root, manifest, materialized, warnings):
        files = publish_files(root, manifest)
        result = target_for(uri)(files, root, uri, options)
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

    m = ds.manifest
    source_sha = manifest_sha256(ds)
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
                       mode="create", commit_every=64, provenance=provenance, extra=m.extra,
                       roles=m.roles, setting=m.setting) as w:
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
    return load_manifest(out / MANIFEST_NAME)


def mirror_remote(ds: Any, out: Path) -> Manifest:
    """Copy a whole remote dataset byte for byte into ``out`` (every file sha256-verified)."""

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
