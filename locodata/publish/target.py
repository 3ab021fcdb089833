"""What a publish target is: the files to publish, the result, the options, and the registry
that maps a URL's scheme to the target that uploads there.

A target is a function ``target(files, root, uri, options) -> PublishResult`` that uploads
``files`` (the manifest last) to ``uri``. Built in: the Hugging Face hub (``hf://``,
:mod:`locodata.publish.hub`) and every other fsspec URL (folders, ``s3://``, ``gs://``:
:mod:`locodata.publish.bucket`). :func:`register_target` adds one for another scheme.

Example:
    >>> target_for("s3://bucket/pool").__name__
    'fsspec_target'
"""

from __future__ import annotations

import importlib
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Protocol

from locodata.errors import LocoDataError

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




@dataclass(frozen=True)
class PublishOptions:
    """The options of :func:`locodata.publish`; each target reads the ones it supports."""

    private: bool = False
    message: str | None = None
    storage_options: Mapping[str, Any] | None = None
    large_folder: bool | None = None
    token: str | None = None
    verify: bool = False


class PublishTarget(Protocol):
    """Uploads ``files`` (read from the local dataset ``root``) to ``uri``, manifest last."""

    def __call__(self, files: list[PublishFile], root: Path, uri: str,
                 options: PublishOptions) -> PublishResult: ...


#: scheme -> the target (``module:function``, imported on first use, or the function itself);
#: "*" is every scheme not listed
TARGETS: dict[str, str | PublishTarget] = {
    "hf": "locodata.publish.hub:hub_target",
    "*": "locodata.publish.bucket:fsspec_target",
}


def register_target(scheme: str, target: str | PublishTarget) -> None:
    """Publish URLs ``scheme://...`` with ``target`` (a function or ``"module:function"``)."""
    TARGETS[scheme] = target


def target_for(uri: str) -> PublishTarget:
    """The target that publishes to ``uri`` (by its scheme)."""
    scheme = uri.split("://", 1)[0] if "://" in uri else ""
    target = TARGETS.get(scheme, TARGETS["*"])
    if isinstance(target, str):
        module, _, name = target.partition(":")
        target = getattr(importlib.import_module(module), name)
    return target
