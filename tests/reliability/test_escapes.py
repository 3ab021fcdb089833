"""Paths that try to leave the dataset are refused by name, in every reader (the fuzzers hit
these at random; here each one is pinned down)."""

from __future__ import annotations

import json
import shutil

import pytest

import locodata
from locodata.errors import LocoDataError

ESCAPES = ["../outside.parquet", "/etc/passwd", "data/../../x.parquet", "~/x.parquet"]


@pytest.mark.parametrize("path", ESCAPES)
def test_manifest_shard_path(dataset_template, tmp_path, path):
    root = tmp_path / "ds"
    shutil.copytree(dataset_template.root, root)
    m = json.loads((root / "locodata.json").read_text())
    m["shards"][0]["path"] = path
    (root / "locodata.json").write_text(json.dumps(m))
    with pytest.raises(LocoDataError, match="leaves the dataset"):
        locodata.open(root)
    assert any("leaves the dataset" in p.message for p in locodata.validate(root))


@pytest.mark.parametrize("template", ["../../{chunk_index}/{file_index}.parquet",
                                      "/tmp/{chunk_index}-{file_index}.parquet",
                                      "data/{chunk_index.__class__}/{file_index}.parquet"])
def test_lerobot_data_path(lerobot_template, tmp_path, template):
    from locodata.converters.lerobot import from_lerobot

    src = tmp_path / "lr"
    shutil.copytree(lerobot_template["ours"].root, src)
    info = json.loads((src / "meta/info.json").read_text())
    info["data_path"] = template
    (src / "meta/info.json").write_text(json.dumps(info))
    with pytest.raises(LocoDataError, match="data_path"):
        from_lerobot(src, tmp_path / "out")
    assert not (tmp_path / "out").exists()


def test_lerobot_sidecar_episodes_file(lerobot_template, tmp_path):
    from locodata.converters.lerobot import from_lerobot

    src = tmp_path / "lr"
    shutil.copytree(lerobot_template["ours"].root, src)
    meta = json.loads((src / "meta/locodata.json").read_text())
    meta["episodes_file"] = "../../secret.parquet"
    (src / "meta/locodata.json").write_text(json.dumps(meta))
    with pytest.raises(LocoDataError, match="leaves the dataset"):
        from_lerobot(src, tmp_path / "out")
    assert not (tmp_path / "out").exists()
