"""Small filesystem helpers: atomic writes, checksums, safe relative paths, fsspec access."""

from __future__ import annotations

import hashlib
import json
import os
import shutil
import socket
import sys
import tempfile
from pathlib import Path, PurePosixPath
from typing import Any, Literal

import fsspec

from locodata.errors import FormatError, LocoDataError, StorageError

MANIFEST_NAME = "locodata.json"
EPISODES_NAME = "episodes.parquet"
STATS_NAME = "stats.json"
CARD_NAME = "README.md"
DATA_DIR = "data"


def _current_umask() -> int:
    mask = os.umask(0o022)
    os.umask(mask)
    return mask


#: Mode of files the writer creates (``mkstemp`` alone would give 0600, unreadable to others).
FILE_MODE = 0o666 & ~_current_umask()


def sha256_bytes(data: bytes) -> str:
    return hashlib.sha256(data).hexdigest()


def sha256_file(path: str | Path, chunk: int = 1 << 22) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as f:
        while block := f.read(chunk):
            h.update(block)
    return h.hexdigest()


def fsync_dir(path: str | Path) -> None:
    """fsync a directory so a rename inside it survives a power cut (no-op where unsupported)."""
    try:
        fd = os.open(str(path), os.O_RDONLY)
    except OSError:
        return
    try:
        os.fsync(fd)
    except OSError:
        pass
    finally:
        os.close(fd)


def atomic_write_bytes(path: str | Path, data: bytes) -> None:
    """Write ``data`` to ``path`` via a temp file in the same folder, fsync and rename."""
    path = Path(path)
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    except OSError as exc:
        raise storage_error(path, exc) from None
    try:
        os.fchmod(fd, FILE_MODE)
        with os.fdopen(fd, "wb") as f:
            f.write(data)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException as exc:
        try:
            os.unlink(tmp)
        except OSError:
            pass
        if isinstance(exc, OSError):
            raise storage_error(path, exc) from None
        raise
    fsync_dir(path.parent)


def storage_error(path: str | Path, exc: OSError) -> StorageError:
    """One line naming the file the filesystem refused and why (disk full, read-only ...)."""
    return StorageError(f"{path}: cannot write ({exc.strerror or type(exc).__name__})")


def atomic_write_json(path: str | Path, obj: Any) -> bytes:
    data = (json.dumps(obj, indent=2, sort_keys=False) + "\n").encode()
    atomic_write_bytes(path, data)
    return data


#: Most values a YAML file may expand to (aliases let a tiny file expand exponentially).
MAX_YAML_VALUES = 1_000_000


def load_yaml(text: str) -> Any:
    """``yaml.safe_load`` that refuses documents expanding to more than
    :data:`MAX_YAML_VALUES` values through aliases (a "billion laughs" file would otherwise
    hang whatever walks the result).

    Raises:
        ValueError: the document expands too far (yaml errors pass through as they are).
    """
    import yaml  # noqa: PLC0415 - pyyaml, only for YAML files

    data = yaml.safe_load(text)
    sizes: dict[int, int] = {}

    def expanded(obj: Any) -> int:
        key = id(obj)
        if key in sizes:
            return sizes[key]
        sizes[key] = MAX_YAML_VALUES + 1  # a cycle counts as too large
        children = obj.values() if isinstance(obj, dict) else obj if isinstance(obj, list) else ()
        total = 1
        for child in children:
            total += expanded(child) if isinstance(child, dict | list) else 1
            if total > MAX_YAML_VALUES:
                break
        sizes[key] = total
        return total

    if isinstance(data, dict | list) and expanded(data) > MAX_YAML_VALUES:
        raise ValueError(f"the document expands to more than {MAX_YAML_VALUES} values"
                         " (YAML aliases)")
    return data


def read_config_file(
    path: str | os.PathLike,
    *,
    what: str = "file",
    error: type[LocoDataError] = FormatError,
    default_format: Literal["json", "yaml"] = "json",
) -> Any:
    """Parse a YAML (``.yaml``/``.yml``) or JSON (``.json``) file; other suffixes are read as
    ``default_format``. YAML goes through :func:`load_yaml`.

    Args:
        path: the file.
        what: what the file is, for the message (``"mapping file"``, ``"setting spec"``).
        error: the :class:`~locodata.errors.LocoDataError` subclass to raise.
        default_format: the format of a file whose suffix is neither YAML's nor JSON's.

    Raises:
        LocoDataError: (``error``) one line naming the file: it cannot be read, or it is not
            valid YAML / JSON.

    Example:
        >>> read_config_file("mapping.yaml", what="mapping file")   # doctest: +SKIP
        {'robot': 'go1', 'features': {...}}
    """
    p = Path(path)
    try:
        text = p.read_text()
    except (OSError, UnicodeDecodeError) as exc:
        why = getattr(exc, "strerror", None) or "not UTF-8 text"
        raise error(f"{p}: cannot read the {what} ({why})") from None
    suffix = p.suffix.lower()
    is_yaml = suffix in (".yaml", ".yml") or (suffix != ".json" and default_format == "yaml")
    try:
        return load_yaml(text) if is_yaml else json.loads(text)
    except Exception as exc:  # noqa: BLE001 - yaml and json raise different types
        raise error(f"{p}: not valid {'YAML' if is_yaml else 'JSON'}"
                    f" ({' '.join(str(exc).split())})") from None


def staging_prefix(target: Path) -> str:
    """Name prefix of the hidden folders a staged write of ``target`` builds beside it:
    ``.NAME.HOST-PID-`` (so a later run can tell which builders are gone)."""
    host = "".join(c if c.isalnum() else "_" for c in socket.gethostname())[:32]
    return f".{target.name}.{host}-{os.getpid()}-"


def remove_stale_staging(target: Path) -> list[Path]:
    """Delete staging folders beside ``target`` left by killed processes of this host.

    Only folders named by :func:`staging_prefix` whose process no longer runs are removed;
    those of live processes (or of other hosts sharing the filesystem) are left alone.
    """
    host = "".join(c if c.isalnum() else "_" for c in socket.gethostname())[:32]
    head = f".{target.name}.{host}-"
    removed = []
    try:
        siblings = list(target.parent.iterdir())
    except OSError:
        return removed
    for p in siblings:
        if not p.name.startswith(head) or not p.is_dir():
            continue
        pid = p.name[len(head):].split("-", 1)[0]
        if not pid.isdigit() or _pid_alive(int(pid)):
            continue
        shutil.rmtree(p, ignore_errors=True)
        removed.append(p)
    return removed


def replace_dir(new: Path, target: Path) -> None:
    """Move the folder ``new`` to ``target``, replacing whatever is there.

    Where the kernel offers it (Linux ``renameat2(RENAME_EXCHANGE)``) the two are swapped in
    one atomic step, so a crash leaves either the old or the new folder at ``target``, never
    neither; elsewhere the old one is renamed aside first (a crash in between leaves it as
    ``.NAME.old-*`` beside the target).
    """
    if not target.exists() and not target.is_symlink():
        os.rename(new, target)
    elif target.is_dir() and not target.is_symlink() and _exchange(new, target):
        shutil.rmtree(new)  # now holds the old content
    else:
        trash = target.parent / f".{target.name}.old-{os.getpid()}-{os.urandom(4).hex()}"
        os.rename(target, trash)
        os.rename(new, target)
        shutil.rmtree(trash, ignore_errors=True) if trash.is_dir() else trash.unlink()
    fsync_dir(target.parent)


def _exchange(a: Path, b: Path) -> bool:
    """Atomically swap two paths (Linux renameat2); False where unsupported."""
    if not sys.platform.startswith("linux"):
        return False
    try:
        import ctypes  # noqa: PLC0415 - Linux only (renameat2)

        libc = ctypes.CDLL(None, use_errno=True)
        renameat2 = libc.renameat2
    except (OSError, AttributeError):
        return False
    at_fdcwd, rename_exchange = -100, 2
    return renameat2(at_fdcwd, os.fsencode(a), at_fdcwd, os.fsencode(b), rename_exchange) == 0


def _pid_alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True


def check_relative(path: str, *, what: str) -> str:
    """Refuse absolute paths, ``..`` and backslashes: every manifest path stays inside."""
    p = PurePosixPath(path)
    if (
        not path
        or "\\" in path
        or p.is_absolute()
        or ".." in p.parts
        or path.startswith("~")
        or ":" in p.parts[0]
        or path.endswith("/")
        or p.name in ("", ".")
    ):
        raise FormatError(f"{what}: path '{path}' leaves the dataset (must be relative, no '..')")
    return path


def split_uri(uri: str | os.PathLike) -> tuple[Any, str]:
    """Return ``(fs, root)`` for a local path or any fsspec URL."""
    text = os.fspath(uri)
    if "://" not in text:

        return fsspec.filesystem("file"), str(Path(text).resolve())

    fs, root = fsspec.core.url_to_fs(text)
    return fs, root.rstrip("/")


def is_local(uri: str | os.PathLike) -> bool:
    text = os.fspath(uri)
    return "://" not in text or text.startswith("file://")


def is_local_fs(fs: Any) -> bool:
    """True for fsspec's local filesystem (whose files can be opened, renamed, memory-mapped
    directly)."""
    protocol = getattr(fs, "protocol", "")
    protocols = (protocol,) if isinstance(protocol, str) else tuple(protocol)
    return "file" in protocols or "local" in protocols


def local_path(uri: str | os.PathLike) -> Path:
    text = os.fspath(uri)
    if text.startswith("file://"):
        text = text[len("file://") :]
    return Path(text)
