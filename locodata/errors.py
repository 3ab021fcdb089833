"""Error types raised by locodata.

Every failure caused by bad data, a bad argument or a bad file is a :class:`LocoDataError`
whose message is one line naming the file (where there is one) and what is wrong. The CLI
prints that line and exits non-zero; it never shows a traceback for these.
"""

from __future__ import annotations

import importlib
import os


class LocoDataError(Exception):
    """Base class of every error locodata raises on purpose."""


class FormatError(LocoDataError):
    """A dataset file (manifest, episodes table, shard, stats) is malformed or inconsistent."""


class VersionError(FormatError):
    """The dataset was written by a newer, incompatible major version of the format."""


class WriterError(LocoDataError):
    """The writer refused a step or an episode (wrong dtype, shape, non-finite value, order)."""


class StorageError(WriterError):
    """The filesystem refused a write: disk full, quota, read-only, no permission.

    What was committed before stays intact; the failed file's temp copy is removed.
    """


class SelectionError(LocoDataError):
    """A selection, layout or request cannot be satisfied by the dataset."""


class RobotError(LocoDataError):
    """An unknown robot id or an invalid robot specification."""


class TerrainError(LocoDataError):
    """An unknown or malformed terrain string."""


class MissingExtraError(LocoDataError):
    """An optional dependency is not installed.

    Example:
        >>> raise MissingExtraError("sim", "mujoco")  # doctest: +SKIP
    """

    def __init__(self, extra: str, module: str) -> None:
        super().__init__(
            f"this needs the optional module '{module}': pip install 'locodata[{extra}]'"
        )
        self.extra = extra
        self.module = module


class BrokenDependencyError(LocoDataError):
    """An optional dependency is installed but fails on import (e.g. a bad ``MUJOCO_GL``)."""


def require(module: str, extra: str):
    """Import ``module`` or raise :class:`MissingExtraError` naming the extra to install.

    A module that is installed but raises on import (MuJoCo with ``MUJOCO_GL=osmesa`` and no
    OSMesa library, for one) gives a :class:`BrokenDependencyError` with the cause in one line.
    """

    try:
        return importlib.import_module(module)
    except ImportError as exc:  # pragma: no cover - depends on environment
        raise MissingExtraError(extra, module) from exc
    except Exception as exc:  # noqa: BLE001 - any import-time failure becomes one clear line
        gl = os.environ.get("MUJOCO_GL")
        hint = (f"; MUJOCO_GL={gl} is set: unset it, or install that rendering backend"
                if gl and module.split(".")[0] == "mujoco" else "")
        raise BrokenDependencyError(
            f"'{module}' is installed but failed to import ({type(exc).__name__}: {exc}){hint}"
        ) from exc
