"""Publishing a dataset: to a folder, an fsspec bucket (S3, GCS) or the Hugging Face hub.

Example:
    >>> from locodata.publish import publish
    >>> publish("pool/", "s3://bucket/pool")          # doctest: +SKIP
"""

from __future__ import annotations

from locodata.publish.release import publish
from locodata.publish.target import PublishError, PublishResult

__all__ = ["PublishError", "PublishResult", "publish"]
