"""publish() to and open() from S3, against moto's S3 server on 127.0.0.1 through s3fs."""

from __future__ import annotations

import importlib
import json

import numpy as np
import pytest
import s3fs

import locodata
from locodata.cli import main
from locodata.dataset.remote import locator_of, open_remote, prefetch
from locodata.errors import FormatError
from locodata.publish.target import PublishError


def _publish(pool, s3, prefix="pool"):
    options, bucket, log, fs = s3
    uri = f"s3://{bucket}/{prefix}"
    result = locodata.publish(pool, uri, storage_options=options)
    return uri, result


def test_publish_then_open_remote_reads_only_needed_shards(pool, s3, tmp_path):
    options, bucket, log, fs = s3
    uri, result = _publish(pool, s3)
    assert result.uploaded[-1] == "locodata.json"
    assert sorted(fs.ls(f"{bucket}/pool", detail=False)) == sorted(
        f"{bucket}/pool/{n}" for n in ("README.md", "data", "episodes.parquet", "locodata.json",
                                       "stats.json"))
    local = locodata.open(pool)
    log.clear()
    ds = locodata.open(uri, cache_dir=tmp_path / "cache", storage_options=options)
    assert log.gets(r"/data/") == set()  # opening reads manifest + episodes only
    assert ds.num_episodes == local.num_episodes and ds.stats == local.stats

    sel = ds.select(robot="b2")
    needed = {ds.manifest.shards[i].path for i in set(sel.episodes["shard"].to_pylist())}
    assert 0 < len(needed) < len(ds.manifest.shards)
    batch = sel.loader(batch_size=3, seed=1, normalize=True).sample()
    want = local.select(robot="b2").loader(batch_size=3, seed=1, normalize=True).sample()
    assert np.array_equal(batch.obs, want.obs) and np.array_equal(batch.action, want.action)

    fetched_keys = log.gets(r"/data/shard-")
    assert fetched_keys == {f"/{bucket}/pool/{p}" for p in needed}
    assert sorted(locator_of(ds).fetched) == sorted(f"{uri}/{p}" for p in needed)
    cached = {p.name for p in (tmp_path / "cache").rglob("objects/*.parquet")}
    assert {ds.manifest.shards[i].sha256 + ".parquet" for i in sel.episodes["shard"].to_pylist()} \
        <= cached

    log.clear()  # a second open is served from the cache
    again = locodata.open(uri, cache_dir=tmp_path / "cache", storage_options=options)
    sel2 = again.select(robot="b2")
    for i in sel2.episode_indices:
        assert np.array_equal(sel2.episode(i)["action"], local.episode(i)["action"])
    assert log.gets(r"/data/") == set() and log.gets(r"episodes\.parquet") == set()
    assert locator_of(again).fetched == [] and locator_of(again).cache_hits == len(needed)


def test_prefetch_and_whole_dataset_equal_local(pool, s3, tmp_path):
    options, bucket, log, fs = s3
    uri, _ = _publish(pool, s3)
    ds = open_remote(uri, cache_dir=tmp_path / "c", storage_options=options)
    assert prefetch(ds) == list(range(len(ds.manifest.shards)))
    assert len(locator_of(ds).fetched) == len(ds.manifest.shards)
    local = locodata.open(pool)
    feats = list(local.features)
    a, sa = ds.columns(feats)
    b, sb = local.columns(feats)
    assert np.array_equal(sa, sb) and all(np.array_equal(a[f], b[f]) for f in feats)


def test_corrupted_or_missing_remote_shard_is_named(pool, s3, tmp_path):
    options, bucket, log, fs = s3
    uri, _ = _publish(pool, s3)
    ds = locodata.open(uri, cache_dir=tmp_path / "c1", storage_options=options)
    first, second = ds.manifest.shards[0].path, ds.manifest.shards[1].path
    data = bytearray(fs.cat_file(f"{bucket}/pool/{first}"))
    data[len(data) // 2] ^= 0xFF  # same size, different bytes
    fs.pipe_file(f"{bucket}/pool/{first}", bytes(data))
    fs.rm_file(f"{bucket}/pool/{second}")
    ep_first = int(ds.episodes.filter(
        np.asarray(ds.episodes["shard"].to_pylist()) == 0)["episode_index"][0].as_py())
    ep_second = int(ds.episodes.filter(
        np.asarray(ds.episodes["shard"].to_pylist()) == 1)["episode_index"][0].as_py())
    with pytest.raises(FormatError, match=rf"{uri}/{first}: sha256 does not match"):
        ds.episode(ep_first)
    with pytest.raises(FormatError, match=rf"{uri}/{second}: listed in the manifest but missing"):
        ds.episode(ep_second)
    cached = {p.stem for p in (tmp_path / "c1").rglob("objects/*.parquet")}
    assert cached.isdisjoint({s.sha256 for s in ds.manifest.shards[:2]})  # nothing bad cached
    assert not list((tmp_path / "c1").rglob("*.tmp"))
    # re-publishing trusts the target's manifest for same-size files: only the missing one goes
    result = locodata.publish(pool, uri, storage_options=options)
    assert result.uploaded == [second]
    # verify=True re-hashes what is there and repairs the shard damaged in place
    result = locodata.publish(pool, uri, storage_options=options, verify=True)
    assert result.uploaded == [first]
    fixed = locodata.open(uri, cache_dir=tmp_path / "c2", storage_options=options)
    assert np.array_equal(fixed.episode(ep_first)["action"],
                          locodata.open(pool).episode(ep_first)["action"])


def test_interrupted_s3_publish_resumes_and_is_invisible(pool, s3, tmp_path, monkeypatch):
    options, bucket, log, fs = s3
    pub = importlib.import_module("locodata.publish.bucket")
    real_upload = pub._upload
    done = []

    def crash_after_four(fs_, f, target):
        if len(done) == 4:
            raise ConnectionError("simulated network drop")
        real_upload(fs_, f, target)
        done.append(f.path)

    monkeypatch.setattr(pub, "_upload", crash_after_four)
    with pytest.raises(PublishError, match=r"upload failed \(ConnectionError: simulated.*re-run"):
        locodata.publish(pool, f"s3://{bucket}/pool", storage_options=options)
    with pytest.raises(FormatError, match="no locodata manifest"):
        locodata.open(f"s3://{bucket}/pool", storage_options=options)
    journal = json.loads(fs.cat_file(f"{bucket}/pool/.locodata-publish.json"))
    assert sorted(journal) == sorted(done)
    monkeypatch.setattr(pub, "_upload", real_upload)
    log.clear()
    resumed = locodata.publish(pool, f"s3://{bucket}/pool", storage_options=options)
    assert resumed.skipped == done
    put_keys = {line.split()[1] for line in (m.split('"')[1] for m in log.lines if '"PUT' in m)}
    assert not any(k.endswith(p) for k in put_keys for p in done)
    assert not fs.exists(f"{bucket}/pool/.locodata-publish.json")
    ds = locodata.open(f"s3://{bucket}/pool", storage_options=options)
    assert ds.num_frames == locodata.open(pool).num_frames


def test_cli_publish_with_storage_options_and_env_endpoint(pool, s3, monkeypatch, capsys):
    options, bucket, log, fs = s3
    args = ["publish", str(pool), "--to", f"s3://{bucket}/cli", "-o",
            f"endpoint_url={options['endpoint_url']}", "-o", "key=testing", "-o", "secret=testing"]
    assert main(args) == 0
    assert "uploaded" in capsys.readouterr().out
    monkeypatch.setenv("AWS_ENDPOINT_URL", options["endpoint_url"])
    # with the endpoint in the environment, plain URLs work everywhere (validate, info, open)
    s3fs.S3FileSystem.clear_instance_cache()
    errors = [p for p in locodata.validate(f"s3://{bucket}/cli") if p.severity == "error"]
    assert errors == []
    assert main(["info", f"s3://{bucket}/cli", "--json"]) == 0
    info = json.loads(capsys.readouterr().out)
    assert info["episodes"] == locodata.open(pool).num_episodes
    s3fs.S3FileSystem.clear_instance_cache()


def test_publish_remote_dataset_elsewhere_copies_it_verbatim(pool, s3, tmp_path):
    options, bucket, log, fs = s3
    uri, _ = _publish(pool, s3)
    remote = locodata.open(uri, storage_options=options, cache_dir=tmp_path / "cache")
    result = locodata.publish(remote, f"file://{tmp_path / 'copy'}")
    assert not result.materialized
    copied = (tmp_path / "copy" / "locodata.json").read_bytes()
    assert copied == (pool / "locodata.json").read_bytes()
    for s in remote.manifest.shards:
        assert (tmp_path / "copy" / s.path).read_bytes() == (pool / s.path).read_bytes()
    sel = locodata.publish(remote.select(robot="go1"), f"file://{tmp_path / 'go1'}")
    assert sel.materialized and set(locodata.open(tmp_path / "go1").robot_ids) == {"go1"}
