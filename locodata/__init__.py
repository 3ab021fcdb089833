"""locodata: a format standard and toolkit for cross-robot quadruped locomotion demonstrations.

Example:
    >>> import locodata
    >>> ds = locodata.open("pool/")                          # doctest: +SKIP
    >>> batch = ds.loader(layout="groq57", batch_size=8).sample()   # doctest: +SKIP
"""

from __future__ import annotations

# ``compose`` and ``publish`` are bound eagerly (both are light) so that they are the functions,
# not the wings ``locodata.compose`` / ``locodata.publish`` that importing a submodule of either
# would otherwise leave under these names.
from locodata import robots
from locodata.compose.composer import compose
from locodata.dataset.batch import Batch
from locodata.dataset.loader import Loader
from locodata.dataset.opener import open_dataset
from locodata.dataset.reader import Dataset
from locodata.dataset.validate import Problem, validate
from locodata.dataset.writer import DatasetWriter
from locodata.errors import FormatError, LocoDataError, SelectionError, WriterError
from locodata.format.layouts import Layout, Term, get_layout, register_layout
from locodata.format.models import FORMAT_VERSION, Manifest, RobotSpec
from locodata.format.terrain import TerrainSpec
from locodata.publish.release import publish
from locodata.version import __version__

open = open_dataset  # noqa: A001 - the public name is locodata.open


__all__ = [
    "__version__",
    # the format
    "FORMAT_VERSION", "Manifest", "RobotSpec", "TerrainSpec", "robots",
    # reading and writing datasets
    "Dataset", "DatasetWriter", "open", "open_dataset",
    # checking them
    "Problem", "validate",
    # feeding a trainer
    "Batch", "Layout", "Loader", "Term", "get_layout", "register_layout",
    # composing and publishing
    "compose", "publish",
    # errors
    "FormatError", "LocoDataError", "SelectionError", "WriterError",
]
