"""The hub side, offline: the card + layout load with `datasets`, and the commit plan."""

from __future__ import annotations

import shutil
import subprocess

import huggingface_hub as hf
import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
import pytest
import yaml
from huggingface_hub.hf_api import RepoFile

import locodata
from locodata.publish.hub import (
    HubTarget,
    entry_from_repo_file,
    git_blob_sha1,
    parse_hf_uri,
    plan_hub_operations,
)
from locodata.publish.release import publish_files
from locodata.publish.target import PublishError


@pytest.fixture(scope="module")
def published(pool, tmp_path_factory):
    out = tmp_path_factory.mktemp("hub") / "repo"
    locodata.publish(pool, f"file://{out}")
    return out


def _front_matter(text: str) -> dict:
    assert text.startswith("---\n")
    return yaml.safe_load(text.split("---\n")[1])


def test_card_front_matter(published, pool):
    text = (published / "README.md").read_text()
    meta = _front_matter(text)
    assert meta["license"] == "cc-by-4.0" and meta["task_categories"] == ["robotics"]
    assert {"locodata", "go1", "b2", "aliengo"} <= set(meta["tags"])
    configs = {c["config_name"]: c for c in meta["configs"]}
    assert configs["default"]["data_files"] == [{"split": "train", "path": "data/*.parquet"}]
    card = hf.DatasetCard(text)  # parses offline, as the hub will
    assert card.data.task_categories == ["robotics"] and len(card.data.configs) == 2


def test_load_dataset_reads_frames_and_episodes_through_configs(published, pool):
    import datasets
    frames = datasets.load_dataset(str(published), split="train")
    manifest = locodata.open(pool).manifest
    assert frames.num_rows == manifest.counts.frames
    assert set(manifest.features) <= set(frames.column_names)
    shards = pa.concat_tables([pq.read_table(pool / s.path) for s in manifest.shards])
    expect = np.stack(shards["action"].to_numpy(zero_copy_only=False))
    assert np.array_equal(np.asarray(frames["action"], np.float32), expect)
    assert frames["episode_index"] == shards["episode_index"].to_pylist()
    episodes = datasets.load_dataset(str(published), "episodes", split="train")
    assert episodes.num_rows == manifest.counts.episodes
    assert episodes["robot_id"] == locodata.open(pool).episodes["robot_id"].to_pylist()


def _mirror(files) -> dict[str, RepoFile]:
    """What the hub would list after a complete upload of ``files`` (parquet via LFS)."""
    out = {}
    for f in files:
        data = f.read()
        lfs = ({"size": f.size, "oid": f.sha256, "pointerSize": 134}
               if f.path.endswith(".parquet") else None)
        out[f.path] = RepoFile(path=f.path, size=f.size, oid=git_blob_sha1(data), lfs=lfs)
    return out


def test_plan_for_new_repo_adds_everything_manifest_last(published):
    manifest = locodata.open(published).manifest
    files = publish_files(published, manifest)
    ops, result = plan_hub_operations(files, {}, HubTarget("org/pool", None, "sub"))
    assert all(isinstance(op, hf.CommitOperationAdd) for op in ops)
    assert [op.path_in_repo for op in ops] == [f"sub/{f.path}" for f in files]
    assert ops[-1].path_in_repo == "sub/locodata.json" and result.skipped == []


def test_plan_skips_what_is_there_and_deletes_stale_shards(published, tmp_path):
    files = publish_files(published, locodata.open(published).manifest)
    remote = {p: entry_from_repo_file(rf) for p, rf in _mirror(files).items()}
    ops, result = plan_hub_operations(files, remote, HubTarget("org/pool"))
    assert ops == [] and len(result.skipped) == len(files)

    changed = files[1]
    remote[changed.path] = entry_from_repo_file(RepoFile(
        path=changed.path, size=changed.size, oid="0" * 40,
        lfs={"size": changed.size, "oid": "f" * 64, "pointerSize": 134}))
    remote["data/shard-99999.parquet"] = remote[files[0].path]
    card = next(f for f in files if f.path == "README.md")
    remote["README.md"] = entry_from_repo_file(RepoFile(path="README.md", size=card.size,
                                                        oid=git_blob_sha1(b"x" * card.size)))
    ops, result = plan_hub_operations(files, remote, HubTarget("org/pool"))
    kinds = [(type(op).__name__, op.path_in_repo) for op in ops]
    assert kinds == [("CommitOperationAdd", changed.path), ("CommitOperationAdd", "README.md"),
                     ("CommitOperationDelete", "data/shard-99999.parquet")]
    assert result.deleted == ["data/shard-99999.parquet"]


@pytest.mark.skipif(shutil.which("git") is None, reason="git not installed")
def test_git_blob_sha1_matches_git(tmp_path):
    path = tmp_path / "f.json"
    path.write_bytes(b'{"a": 1}\n')
    out = subprocess.run(["git", "hash-object", str(path)], capture_output=True, text=True,
                         check=True).stdout.strip()
    assert git_blob_sha1(path.read_bytes()) == out


def test_parse_hf_uri():
    assert parse_hf_uri("hf://datasets/org/name") == HubTarget("org/name", None, "")
    assert parse_hf_uri("hf://datasets/org/name@dev/a/b") == HubTarget("org/name", "dev", "a/b")
    for bad in ("hf://org/name", "hf://datasets/org", "hf://datasets/org/name@"):
        with pytest.raises(PublishError, match="hf://"):
            parse_hf_uri(bad)


def test_hub_publish_offline_fails_cleanly(pool):
    with pytest.raises(PublishError, match=r"hf://datasets/org/pool: hub upload failed.*ffline"):
        locodata.publish(pool, "hf://datasets/org/pool")
