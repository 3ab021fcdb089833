"""open() of other URL kinds: plain HTTP, a view whose source is remote too, offline hub."""

from __future__ import annotations

import functools
import shutil
import threading
from http.server import SimpleHTTPRequestHandler, ThreadingHTTPServer

import numpy as np
import pytest
from hub_helpers import make_view

import locodata
from locodata.dataset.remote import locator_of
from locodata.errors import FormatError


class _QuietHandler(SimpleHTTPRequestHandler):
    def log_message(self, *args) -> None:
        pass


def test_open_over_plain_http(pool, tmp_path):
    import aiohttp  # noqa: F401 - fsspec's HTTP filesystem needs it (s3fs, in dev)
    out = tmp_path / "site"
    locodata.publish(pool, f"file://{out}")
    server = ThreadingHTTPServer(("127.0.0.1", 0), functools.partial(_QuietHandler,
                                                                     directory=str(out)))
    thread = threading.Thread(target=server.serve_forever, daemon=True)
    thread.start()
    try:
        url = f"http://127.0.0.1:{server.server_address[1]}"
        ds = locodata.open(url, cache_dir=tmp_path / "cache")
        sel = ds.select(robot="aliengo")
        local = locodata.open(pool).select(robot="aliengo")
        assert np.array_equal(sel.columns(["joint_pos"])[0]["joint_pos"],
                              local.columns(["joint_pos"])[0]["joint_pos"])
        assert len(locator_of(ds).fetched) == len(set(sel.episodes["shard"].to_pylist()))
    finally:
        server.shutdown()
        thread.join()


def test_remote_view_follows_its_remote_source(pool, s3, tmp_path):
    options, bucket, log, fs = s3
    shutil.copytree(pool, tmp_path / "pool")  # same relative layout here and in the bucket
    view = make_view(tmp_path / "pool", tmp_path / "views" / "go1", "go1")
    assert view.joinpath("locodata.json").read_text().count('"../../pool"') == 1
    fs.put(str(pool) + "/", f"{bucket}/pool/", recursive=True)
    fs.put(str(view) + "/", f"{bucket}/views/go1/", recursive=True)
    remote = locodata.open(f"s3://{bucket}/views/go1", storage_options=options,
                           cache_dir=tmp_path / "cache")
    assert remote.manifest.is_view
    local = locodata.open(view)
    for i in local.episode_indices:
        assert np.array_equal(remote.episode(i)["action"], local.episode(i)["action"])
    assert all(p.startswith(f"s3://{bucket}/pool/data/") for p in locator_of(remote).fetched)


def test_open_hub_url_offline_is_one_clear_error():
    with pytest.raises(FormatError, match=r"hf://datasets/org/none/locodata.json: .*offline"):
        locodata.open("hf://datasets/org/none")


def test_open_url_without_dataset(s3):
    options, bucket, log, fs = s3
    with pytest.raises(FormatError, match=rf"s3://{bucket}/empty/locodata.json: no locodata"):
        locodata.open(f"s3://{bucket}/empty", storage_options=options)
