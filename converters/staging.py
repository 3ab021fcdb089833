"""Write a converter's output into a hidden temp folder and move it into place only when done.

A failed or interrupted conversion therefore never leaves a half-written dataset at the target.

Example:
    >>> with staged_output("/tmp/out-ds") as tmp:      # doctest: +SKIP
    ...     (tmp / "meta").mkdir()
"""

from __future__ import annotations

import contextlib
import os
import shutil
import tempfile
from collections.abc import Iterator
from pathlib import Path

from locodata.errors import LocoDataError
from locodata.format.files import remove_stale_staging, replace_dir, staging_prefix


class OutputExistsError(LocoDataError):
    """The conversion target exists and overwriting was not asked for."""


def check_target(out: str | os.PathLike, *, overwrite: bool) -> Path:
    """Refuse a target that exists as a file, or as a non-empty folder without ``overwrite``."""
    target = Path(out)
    if target.is_file():
        raise OutputExistsError(f"{target}: exists and is a file (give a folder path)")
    if target.is_dir() and any(target.iterdir()) and not overwrite:
        raise OutputExistsError(
            f"{target}: exists and is not empty (pass --overwrite to replace it)"
        )
    return target


@contextlib.contextmanager
def staged_output(out: str | os.PathLike, *, overwrite: bool = False) -> Iterator[Path]:
    """Yield a temp folder beside ``out``: on success it replaces ``out``, on error it is gone."""

    target = check_target(out, overwrite=overwrite)
    target.parent.mkdir(parents=True, exist_ok=True)
    remove_stale_staging(target)  # left by a killed conversion
    tmp = Path(tempfile.mkdtemp(prefix=staging_prefix(target), suffix=".partial",
                                dir=target.parent))
    try:
        yield tmp
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise

    try:
        replace_dir(tmp, target)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
