"""publish() to file:// targets: layout, idempotence, resume, refusal, views and selections."""

from __future__ import annotations

import importlib
import json
import shutil

import numpy as np
import pytest
from hub_helpers import make_view

import locodata
from locodata.cli import main
from locodata.errors import FormatError
from locodata.publish.bucket import JOURNAL_NAME
from locodata.publish.target import PublishError


def _same_frames(a, b) -> None:
    assert a.num_episodes == b.num_episodes
    feats = list(a.features)
    ca, sa = a.columns(feats)
    cb, sb = b.columns(feats)
    assert np.array_equal(sa, sb)
    for f in feats:
        assert np.array_equal(ca[f], cb[f]), f


def test_publish_to_folder_is_complete_and_valid(pool, tmp_path):
    out = tmp_path / "published"
    result = locodata.publish(pool, f"file://{out}")
    manifest = locodata.open(pool).manifest
    expected = [s.path for s in manifest.shards] + ["episodes.parquet", "stats.json",
                                                    "README.md", "locodata.json"]
    assert result.uploaded == expected  # manifest last
    assert result.skipped == [] and not result.materialized
    assert [p for p in locodata.validate(out) if p.severity == "error"] == []
    assert (out / "locodata.json").read_bytes() == (pool / "locodata.json").read_bytes()
    assert not (out / JOURNAL_NAME).exists()
    _same_frames(locodata.open(pool), locodata.open(f"file://{out}"))


def test_second_publish_uploads_nothing(pool, tmp_path):
    out = tmp_path / "published"
    locodata.publish(pool, f"file://{out}")
    again = locodata.publish(locodata.open(pool), f"file://{out}")
    assert again.uploaded == [] and again.deleted == []
    assert len(again.skipped) == len(locodata.open(pool).manifest.shards) + 4


def test_interrupted_publish_resumes(pool, tmp_path, monkeypatch):
    pub = importlib.import_module("locodata.publish.bucket")

    out = tmp_path / "published"
    real_upload = pub._upload
    calls = []

    def crash_after_three(fs, f, target):
        if len(calls) == 3:
            raise KeyboardInterrupt("simulated crash")
        calls.append(f.path)
        real_upload(fs, f, target)

    monkeypatch.setattr(pub, "_upload", crash_after_three)
    with pytest.raises(KeyboardInterrupt):
        locodata.publish(pool, f"file://{out}")
    assert not (out / "locodata.json").exists()  # a reader sees no dataset, not half of one
    with pytest.raises(FormatError, match="no locodata manifest"):
        locodata.open(out)
    assert sorted(json.loads((out / JOURNAL_NAME).read_text())) == sorted(calls)
    monkeypatch.setattr(pub, "_upload", real_upload)
    resumed = locodata.publish(pool, f"file://{out}")
    assert resumed.skipped == calls
    assert set(resumed.uploaded).isdisjoint(calls) and resumed.uploaded[-1] == "locodata.json"
    assert [p for p in locodata.validate(out) if p.severity == "error"] == []


def test_damaged_target_file_is_reuploaded(pool, tmp_path):
    out = tmp_path / "published"
    locodata.publish(pool, f"file://{out}")
    shard = locodata.open(pool).manifest.shards[1].path
    data = bytearray((out / shard).read_bytes())
    data[len(data) // 2] ^= 0xFF
    (out / shard).write_bytes(bytes(data[:-1]))  # truncated: size differs
    (out / locodata.open(pool).manifest.shards[0].path).unlink()
    again = locodata.publish(pool, f"file://{out}")
    assert sorted(again.uploaded) == sorted([shard, locodata.open(pool).manifest.shards[0].path])
    assert [p for p in locodata.validate(out) if p.severity == "error"] == []


def test_republish_after_append_deletes_stale_shards(pool, tmp_path):
    from locodata.dataset.synthetic import make_synthetic_dataset

    src = tmp_path / "src"
    shutil.copytree(pool, src)
    out = tmp_path / "published"
    locodata.publish(src, f"file://{out}")
    old = {s.path for s in locodata.open(src).manifest.shards}
    make_synthetic_dataset(src, robots=["go1"], terrains=["flat"], episodes_per_group=3,
                           length=30, mode="append", shard_size_mb=0.05, seed=9)
    new = {s.path for s in locodata.open(src).manifest.shards}
    assert old - new, "the append should have compacted some shards away"
    result = locodata.publish(src, f"file://{out}")
    assert set(result.deleted) == old - new
    on_disk = {f"data/{p.name}" for p in (out / "data").glob("*.parquet")}
    assert on_disk == new
    _same_frames(locodata.open(src), locodata.open(out))


def test_refuses_invalid_dataset_naming_the_problem(pool, tmp_path):
    src = tmp_path / "src"
    shutil.copytree(pool, src)
    shard = locodata.open(src).manifest.shards[2].path
    data = bytearray((src / shard).read_bytes())
    data[100] ^= 0x01
    (src / shard).write_bytes(bytes(data))
    with pytest.raises(PublishError, match=rf"refusing to publish.*{shard}.*sha256"):
        locodata.publish(src, f"file://{tmp_path / 'out'}")
    assert not (tmp_path / "out").exists()


def test_view_is_materialised(pool, tmp_path):
    view = make_view(pool, tmp_path / "views" / "go1", "go1")
    result = locodata.publish(view, f"file://{tmp_path / 'out'}")
    assert result.materialized
    published = locodata.open(tmp_path / "out")
    assert not published.manifest.is_view
    assert published.manifest.roles == {"go1": "FS"} and published.manifest.setting == "custom"
    assert published.manifest.provenance.sources[0].uri == str(view)
    assert published.stats is not None
    _same_frames(locodata.open(view), published)
    assert [p for p in locodata.validate(tmp_path / "out") if p.severity == "error"] == []


def test_selection_is_materialised(pool, tmp_path):
    sel = locodata.open(pool).select(robot="b2", skill="stair")
    result = locodata.publish(sel, f"file://{tmp_path / 'out'}")
    assert result.materialized
    published = locodata.open(tmp_path / "out")
    assert set(published.robot_ids) == {"b2"} and published.num_episodes == sel.num_episodes
    _same_frames(sel, published)


def test_cli_publish_and_refusal(pool, tmp_path, capsys):
    out = tmp_path / "cli-out"
    assert main(["publish", str(pool), "--to", f"file://{out}", "--json"]) == 0
    printed = json.loads(capsys.readouterr().out)
    assert printed["uploaded"][-1] == "locodata.json"
    assert main(["publish", str(pool), "--to", f"file://{out}"]) == 0
    assert "uploaded 0 file(s)" in capsys.readouterr().out
    broken = tmp_path / "broken"
    shutil.copytree(pool, broken)
    (broken / "episodes.parquet").write_bytes(b"not parquet")
    assert main(["publish", str(broken), "--to", f"file://{tmp_path / 'x'}"]) == 1
    err = capsys.readouterr().err.strip()
    assert err.startswith("error:") and "episodes.parquet" in err and len(err.splitlines()) == 1


def test_composed_setting_view_publishes_with_its_role_table(tmp_path):
    from locodata.compose import composer
    from locodata.dataset.synthetic import make_synthetic_dataset

    make_synthetic_dataset(tmp_path / "pool", robots=["go1", "stoch3", "aliengo"],
                           terrains=["flat", "stairs:0.13", "stairs:0.17"], episodes_per_group=2,
                           length=(20, 40), shard_size_mb=0.02)
    view = composer.compose(3, tmp_path / "pool", tmp_path / "view", episodes_per_group=2)
    assert view.manifest.is_view
    result = locodata.publish(view, f"file://{tmp_path / 'out'}")
    published = locodata.open(tmp_path / "out")
    assert result.materialized and not published.manifest.is_view
    assert published.manifest.roles == view.manifest.roles  # ZS robots keep their role too
    assert published.manifest.setting == view.manifest.setting
    assert set(published.manifest.robots) == set(view.manifest.robots)
    _same_frames(view, published)
    assert [p for p in locodata.validate(tmp_path / "out") if p.severity == "error"] == []


def test_foreign_parquet_files_are_left_alone_with_a_warning(pool, tmp_path):
    out = tmp_path / "published"
    (out / "data").mkdir(parents=True)
    (out / "data" / "someone-elses.parquet").write_bytes(b"PAR1")
    result = locodata.publish(pool, f"file://{out}")
    assert (out / "data" / "someone-elses.parquet").exists() and result.deleted == []
    assert any("someone-elses.parquet" in w and "not part of this dataset" in w
               for w in result.warnings)
