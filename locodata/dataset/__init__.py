"""Datasets: open (local or remote), write (one commit protocol), load batches, validate.

Example:
    >>> from locodata.dataset import open_dataset
    >>> ds = open_dataset("pool/")                                  # doctest: +SKIP
    >>> batch = ds.loader(layout="groq57", batch_size=8).sample()   # doctest: +SKIP
"""

from __future__ import annotations

from locodata.dataset.batch import Batch
from locodata.dataset.loader import Loader
from locodata.dataset.opener import open_dataset
from locodata.dataset.reader import Dataset
from locodata.dataset.validate import Problem, validate
from locodata.dataset.writer import DatasetWriter

__all__ = [
    # reading
    "Dataset", "open_dataset",
    # writing
    "DatasetWriter",
    # training batches
    "Batch", "Loader",
    # checking
    "Problem", "validate",
]
