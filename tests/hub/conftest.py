"""Fixtures for publish / remote tests: offline hub, a local moto S3 server, small datasets."""

from __future__ import annotations

import logging
import os
import re
import sys
import tempfile
import uuid
from pathlib import Path

import pytest

# Never touch a hub: set before any test module imports huggingface_hub / datasets.
os.environ["HF_HUB_OFFLINE"] = "1"
os.environ["HF_DATASETS_OFFLINE"] = "1"
os.environ["HF_HOME"] = tempfile.mkdtemp(prefix="locodata-test-hf-")

CREDENTIALS = {"key": "testing", "secret": "testing"}


@pytest.fixture(autouse=True)
def _isolated_cache(tmp_path, monkeypatch):
    monkeypatch.setenv("LOCODATA_CACHE", str(tmp_path / "locodata-cache"))
    monkeypatch.setenv("HF_HUB_OFFLINE", "1")
    if "huggingface_hub" in sys.modules:  # imported before this conftest ran: force offline
        from huggingface_hub import constants
        from huggingface_hub.utils import reset_sessions

        monkeypatch.setattr(constants, "HF_HUB_OFFLINE", True)
        reset_sessions()


@pytest.fixture(scope="session")
def pool(tmp_path_factory) -> Path:
    """A small synthetic dataset with several shards (read-only: copy before modifying)."""
    from locodata.dataset.synthetic import make_synthetic_dataset

    root = tmp_path_factory.mktemp("pool") / "pool"
    make_synthetic_dataset(root, robots=["go1", "b2", "aliengo"], terrains=["flat", "stairs:0.13"],
                           episodes_per_group=2, length=(20, 40), shard_size_mb=0.012, seed=3)
    return root


class RequestLog(logging.Handler):
    """Collects the request lines moto's server logs (through werkzeug)."""

    def __init__(self) -> None:
        super().__init__()
        self.lines: list[str] = []

    def emit(self, record: logging.LogRecord) -> None:
        self.lines.append(re.sub(r"\x1b\[[0-9;]*m", "", record.getMessage()))

    def gets(self, pattern: str) -> set[str]:
        """Distinct object keys fetched with GET whose path matches ``pattern``."""
        keys = set()
        for line in self.lines:
            m = re.search(r'"GET (/\S+) HTTP', line)
            if m and re.search(pattern, m.group(1).split("?")[0]):
                keys.add(m.group(1).split("?")[0])
        return keys

    def clear(self) -> None:
        self.lines.clear()


@pytest.fixture(scope="session")
def moto_server():
    """moto's S3 server on 127.0.0.1 (a real HTTP endpoint s3fs talks to)."""
    import moto.server as server_mod
    import s3fs  # noqa: F401 - the hub extra (in dev) must be installed
    saved = {k: os.environ.get(k) for k in ("AWS_ACCESS_KEY_ID", "AWS_SECRET_ACCESS_KEY",
                                            "AWS_DEFAULT_REGION")}
    os.environ.update(AWS_ACCESS_KEY_ID="testing", AWS_SECRET_ACCESS_KEY="testing",
                      AWS_DEFAULT_REGION="us-east-1")
    server = server_mod.ThreadedMotoServer(ip_address="127.0.0.1", port=0, verbose=False)
    server.start()
    host, port = server.get_host_and_port()
    log = RequestLog()
    werkzeug = logging.getLogger("werkzeug")
    werkzeug.addHandler(log)
    werkzeug.setLevel(logging.INFO)
    yield f"http://{host}:{port}", log
    werkzeug.removeHandler(log)
    server.stop()
    for k, v in saved.items():
        if v is None:
            os.environ.pop(k, None)
        else:
            os.environ[k] = v


@pytest.fixture
def s3(moto_server):
    """``(storage_options, bucket, request_log, fs)`` with a fresh bucket for this test."""
    import s3fs

    endpoint, log = moto_server
    options = {"endpoint_url": endpoint, **CREDENTIALS}
    fs = s3fs.S3FileSystem(**options)
    bucket = f"t-{uuid.uuid4().hex[:12]}"
    fs.mkdir(bucket)
    log.clear()
    return options, bucket, log, fs
