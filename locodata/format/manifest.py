"""Reading and checking a dataset's manifest (``locodata.json``).

Example:
    >>> manifest = load_manifest("pool/locodata.json")      # doctest: +SKIP
    >>> manifest.counts.episodes                             # doctest: +SKIP
    120
"""

from __future__ import annotations

import json
import os
import re
import typing
import warnings
from pathlib import Path
from typing import Any

from pydantic import BaseModel, ValidationError

from locodata.errors import FormatError, VersionError, WriterError
from locodata.format.files import check_relative
from locodata.format.models import FORMAT_NAME, FORMAT_VERSION, Manifest

MAX_MANIFEST_BYTES = 64 * 1024 * 1024
SUPPORTED_MAJOR = int(FORMAT_VERSION.split(".")[0])
#: ``MAJOR.MINOR`` without leading zeros
_VERSION = re.compile(r"^(0|[1-9][0-9]*)\.(0|[1-9][0-9]*)$")


def parse_manifest(data: bytes, where: str) -> Manifest:
    """Parse and check manifest bytes; errors name ``where`` and the first problem."""
    if len(data) > MAX_MANIFEST_BYTES:
        raise FormatError(f"{where}: manifest is larger than {MAX_MANIFEST_BYTES} bytes")
    try:
        obj = json.loads(data, parse_constant=_no_constant)
    except (ValueError, RecursionError, UnicodeDecodeError) as exc:
        raise FormatError(f"{where}: not valid JSON ({' '.join(str(exc).split())})") from None
    if not isinstance(obj, dict):
        raise FormatError(f"{where}: the manifest must be a JSON object")
    if obj.get("format") != FORMAT_NAME:
        raise FormatError(f"{where}: not a locodata manifest (format={obj.get('format')!r})")
    version = obj.get("format_version")
    if not isinstance(version, str) or not _VERSION.match(version):
        raise FormatError(f"{where}: format_version {version!r} is not MAJOR.MINOR (e.g."
                          f" {FORMAT_VERSION!r}); every manifest states its version")
    major = int(version.split(".")[0])
    if major > SUPPORTED_MAJOR:
        raise VersionError(
            f"{where}: format_version {version} is newer than this locodata supports "
            f"({FORMAT_VERSION}); upgrade locodata (pip install -U locodata)"
        )
    if major < SUPPORTED_MAJOR:
        raise VersionError(f"{where}: format_version {version} is older than any this locodata"
                           f" reads ({SUPPORTED_MAJOR}.x)")
    if newer_minor(version):  # a 1.y reader reads any 1.z: fields added later are ignored
        obj = json.loads(data, parse_constant=_no_constant)
        ignored = unknown_fields(obj, Manifest, prune=True)
        if ignored:
            warnings.warn(f"{where}: format_version {version} is newer than this locodata's"
                          f" ({FORMAT_VERSION}); ignoring the field(s) it does not know:"
                          f" {', '.join(ignored[:8])}" + (" …" if len(ignored) > 8 else ""),
                          RuntimeWarning, stacklevel=3)
    try:
        manifest = Manifest.model_validate(obj)
    except ValidationError as exc:
        err = exc.errors()[0]
        loc = ".".join(str(p) for p in err["loc"])
        raise FormatError(f"{where}: manifest field '{loc}': {err['msg']}") from None
    except RecursionError:
        raise FormatError(f"{where}: manifest is nested too deeply") from None
    for s in manifest.shards:
        check_relative(s.path, what=f"{where}: shard")
        if s.source is not None and (
            manifest.provenance is None or s.source >= len(manifest.provenance.sources)
        ):
            raise FormatError(
                f"{where}: shard '{s.path}' names source {s.source}, which is not listed"
            )
    check_relative(manifest.episodes_file.path, what=f"{where}: episodes_file")
    if manifest.stats is not None:
        check_relative(manifest.stats.path, what=f"{where}: stats")
    return manifest


def _no_constant(token: str) -> Any:
    """JSON has no NaN or Infinity: Python's reader would accept the tokens, the format not."""
    raise ValueError(f"{token} is not a JSON number")


def check_appendable(path: str | os.PathLike) -> None:
    """Refuse to rewrite the manifest at ``path`` when its format is a newer minor version than
    this locodata's: the rewrite (an append, a repair) would drop the fields it does not know.

    Raises:
        WriterError: naming both versions; an unreadable manifest is left to the caller.
    """
    try:
        version = json.loads(Path(path).read_bytes()).get("format_version")
    except (OSError, ValueError, AttributeError):
        return
    if newer_minor(version):
        raise WriterError(f"{path}: format_version {version} is newer than this locodata's"
                          f" ({FORMAT_VERSION}); writing to it would drop the fields this"
                          " version does not know: upgrade locodata, or write a new dataset")


def newer_minor(version: Any) -> bool:
    """True for ``MAJOR.MINOR`` of this major version with a newer minor than this locodata's."""
    parts = version.split(".") if isinstance(version, str) else []
    if len(parts) != 2 or not all(p.isdigit() for p in parts):
        return False
    mine = [int(p) for p in FORMAT_VERSION.split(".")]
    return int(parts[0]) == mine[0] and int(parts[1]) > mine[1]


def unknown_fields(obj: Any, model: type, *, prune: bool = False, path: str = "") -> list[str]:
    """Dotted paths of keys in ``obj`` that ``model`` (a pydantic model) does not define,
    following nested models, lists and dicts of models; ``prune`` deletes them in place."""


    def models_in(annotation: Any) -> list[tuple[str, type]]:
        origin, args = typing.get_origin(annotation), typing.get_args(annotation)
        if isinstance(annotation, type) and issubclass(annotation, BaseModel):
            return [("", annotation)]
        if origin in (list, dict):
            inner = args[-1] if args else None
            return [("[]" if origin is list else "{}", m) for _, m in models_in(inner)]
        return [m for a in args for m in models_in(a)]  # Optional / Union

    if not isinstance(obj, dict):
        return []
    found = []
    for key in list(obj):
        field = model.model_fields.get(key)
        where = f"{path}.{key}" if path else key
        if field is None:
            found.append(where)
            if prune:
                del obj[key]
            continue
        for kind, sub in models_in(field.annotation):
            value = obj[key]
            if kind == "[]" and isinstance(value, list):
                items = [(f"{where}[{i}]", v) for i, v in enumerate(value)]
            elif kind == "{}" and isinstance(value, dict):
                items = [(f"{where}.{k}", v) for k, v in value.items()]
            else:
                items = [(where, value)] if kind == "" else []
            for item_path, item in items:
                found += unknown_fields(item, sub, prune=prune, path=item_path)
    return found


def load_manifest(path: str | os.PathLike) -> Manifest:
    """Read ``locodata.json`` from a local path."""
    p = Path(path)
    try:
        data = p.read_bytes()
    except FileNotFoundError:
        raise FormatError(f"{p}: no locodata manifest here") from None
    except OSError as exc:
        raise FormatError(f"{p}: cannot read ({exc.strerror})") from None
    return parse_manifest(data, str(p))
