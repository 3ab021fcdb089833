"""Opening a dataset: a local folder, or any fsspec URL with shards fetched on demand.

Example:
    >>> from locodata.dataset.opener import open_dataset
    >>> ds = open_dataset("pool/")                                   # doctest: +SKIP
    >>> ds = open_dataset("hf://datasets/org/pool")                  # doctest: +SKIP
"""

from __future__ import annotations

import os
from typing import Any

from locodata.dataset.reader import Dataset, open_local
from locodata.dataset.remote import open_remote


def open_dataset(
    uri: str | os.PathLike,
    *,
    cache_dir: str | os.PathLike | None = None,
    storage_options: dict[str, Any] | None = None,
) -> Dataset:
    """Open a dataset from a local directory or any fsspec URL.

    Remote URLs (``hf://``, ``s3://`` …) read the manifest and episodes table first and fetch
    shards only when a selection needs them (see :mod:`locodata.dataset.remote`);
    ``storage_options`` go to the remote filesystem (e.g. ``{"endpoint_url": ...}`` for an
    S3-compatible store).
    """
    text = os.fspath(uri)
    if "://" in text and not text.startswith("file://"):
        return open_remote(text, cache_dir=cache_dir, storage_options=storage_options)
    return open_local(text)
