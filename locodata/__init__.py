"""locodata: a format standard and toolkit for cross-robot quadruped locomotion demonstrations.

Example:
    >>> import locodata
    >>> ds = locodata.open("pool/")                          # doctest: +SKIP
    >>> batch = ds.loader(layout="groq57", batch_size=8).sample()   # doctest: +SKIP
"""

from __future__ import annotations

__version__ = "0.1.0"

from locodata import robots  # noqa: E402
from locodata.errors import FormatError, LocoDataError, SelectionError, WriterError  # noqa: E402
from locodata.layouts import Layout, Term, get_layout, register_layout  # noqa: E402
from locodata.loader import Batch, Loader  # noqa: E402
from locodata.models import FORMAT_VERSION, Manifest, RobotSpec  # noqa: E402
from locodata.reader import Dataset, open_dataset  # noqa: E402
from locodata.terrain import TerrainSpec  # noqa: E402
from locodata.validate import Problem, validate  # noqa: E402
from locodata.writer import DatasetWriter  # noqa: E402

open = open_dataset  # noqa: A001 - the public name is locodata.open


def _loader(self: Dataset, **kwargs) -> Loader:
    """Shorthand for ``Loader(ds, **kwargs)``."""
    return Loader(self, **kwargs)


Dataset.loader = _loader  # type: ignore[attr-defined]


def compose(*args, **kwargs):
    """Build a composed setting dataset (see :func:`locodata.compose.compose`)."""
    from locodata.composer import compose as _compose

    return _compose(*args, **kwargs)


# Imported eagerly (it is light): a lazy wrapper named ``publish`` would be replaced by the
# submodule ``locodata.publish`` as soon as anything imports that module.
from locodata.publish import publish  # noqa: E402


def to_hf_dataset(*args, **kwargs):
    """A Hugging Face ``datasets.Dataset`` of the frames (see :mod:`locodata.converters.hf`)."""
    from locodata.converters.hf import to_hf_dataset as _to_hf

    return _to_hf(*args, **kwargs)


__all__ = [
    "FORMAT_VERSION",
    "Batch",
    "Dataset",
    "DatasetWriter",
    "FormatError",
    "Layout",
    "Loader",
    "LocoDataError",
    "Manifest",
    "Problem",
    "RobotSpec",
    "SelectionError",
    "TerrainSpec",
    "Term",
    "WriterError",
    "compose",
    "get_layout",
    "open",
    "open_dataset",
    "publish",
    "register_layout",
    "robots",
    "to_hf_dataset",
    "validate",
]
