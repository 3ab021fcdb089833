"""Views and materialised copies hold the same data; composing is deterministic and seeded."""

from __future__ import annotations

import json

import numpy as np
import pytest

import locodata
from locodata.dataset.synthetic import make_synthetic_dataset
from locodata.errors import SelectionError

FRAME_KEYS = ("frame_index", "timestamp", "terminated", "truncated")


def _same_records(a: dict, b: dict) -> None:
    for key in ("robot_id", "terrain", "skill", "expert", "command", "seed", "length",
                "success", "termination", "perturbation", "extra", "episode_index"):
        assert a[key] == b[key], key


def test_view_and_materialized_copy_load_identical_arrays(pool, tmp_path):
    view = locodata.compose(3, pool.uri, tmp_path / "view", seed=4)
    copy = locodata.compose(3, pool.uri, tmp_path / "copy", seed=4, materialize=True)
    assert view.manifest.is_view and not copy.manifest.is_view
    assert 0 in [r["extra"]["source_episode"] for r in view.episode_rows()]  # at row_offset 0
    assert copy.num_frames == view.num_frames
    assert not any((tmp_path / "view").glob("data/*")), "a view must not copy shards"
    assert locodata.validate(tmp_path / "copy", deep=True) == []

    for (ra, a), (rb, b) in zip(view.iter_episodes(), copy.iter_episodes(), strict=True):
        _same_records(ra, rb)
        assert set(a) == set(b) and len(a["action"]) == len(b["action"]) == ra["length"]
        for key in a:
            if key != "episode_index":  # a view keeps the source's frame episode_index
                np.testing.assert_array_equal(a[key], b[key], err_msg=key)
        np.testing.assert_array_equal(b["episode_index"], rb["episode_index"])
        # and both are exactly the source pool's episode
        src = pool.episode(ra["extra"]["source_episode"])
        np.testing.assert_array_equal(a["episode_index"], src["episode_index"])
        for key in list(view.features) + list(FRAME_KEYS):
            np.testing.assert_array_equal(a[key], src[key], err_msg=key)

    cols_v, starts_v = view.columns(list(view.features))
    cols_c, starts_c = copy.columns(list(copy.features))
    np.testing.assert_array_equal(starts_v, starts_c)
    for key in cols_v:
        np.testing.assert_array_equal(cols_v[key], cols_c[key])

    for mode in ("episodes", "windows"):
        kw = dict(batch_size=4, seed=1, mode=mode, window=None if mode == "episodes" else 8,
                  normalize=True)
        bv = locodata.Loader(view, **kw).sample()
        bc = locodata.Loader(copy, **kw).sample()
        for field in ("obs", "action", "mask", "is_first", "frame_index", "robot_index"):
            np.testing.assert_array_equal(getattr(bv, field), getattr(bc, field), err_msg=field)
    assert view.stats["global"] == copy.stats["global"]
    assert copy.manifest.roles == view.manifest.roles and copy.manifest.setting == "3"
    assert copy.manifest.provenance.sources == view.manifest.provenance.sources


def test_view_provenance_points_at_the_pool(pool, tmp_path):
    view = locodata.compose(1, pool.uri, tmp_path / "view", seed=0)
    prov = view.manifest.provenance
    raw = (pool.fs.open(f"{pool.root}/locodata.json", "rb")).read()
    import hashlib

    assert [(s.uri, s.manifest_sha256) for s in prov.sources] == [
        (pool.root, hashlib.sha256(raw).hexdigest())]
    assert {s.source for s in view.manifest.shards} == {0}
    assert prov.parameters["seed"] == 0 and prov.parameters["episodes_per_group"] == 3
    for rec in view.episode_rows():
        assert rec["extra"]["source"] == 0


def test_same_pool_and_seed_give_byte_identical_manifests(pool, tmp_path):
    for materialize in (False, True):
        a = locodata.compose(2, pool.uri, tmp_path / f"a{materialize}", seed=7,
                             materialize=materialize, episodes_per_group=2)
        b = locodata.compose(2, [pool.uri], tmp_path / f"b{materialize}", seed=7,
                             materialize=materialize, episodes_per_group=2)
        for name in ("locodata.json", "episodes.parquet", "stats.json", "README.md"):
            assert (a.fs.open(f"{a.root}/{name}", "rb").read()
                    == b.fs.open(f"{b.root}/{name}", "rb").read()), name
        assert a.manifest.created == pool.manifest.created


def test_seed_changes_the_selection_and_cells_stay_balanced(pool, tmp_path):
    picks = set()
    for seed in range(5):
        ds = locodata.compose(5, pool.uri, tmp_path / f"s{seed}", seed=seed, episodes_per_group=2)
        picks.add(tuple(r["extra"]["source_episode"] for r in ds.episode_rows()))
        cells = {}
        for rec in ds.episode_rows():
            cells.setdefault((rec["robot_id"], rec["skill"]), []).append(rec["terrain"])
        assert len(cells) == 6 and all(len(v) == 2 for v in cells.values())
        for (_, skill), terrains in cells.items():
            if skill == "stair":  # heights alternate inside a stair cell
                assert sorted(terrains) == ["stairs:0.13", "stairs:0.17"]
    assert len(picks) > 1


def test_stair_heights_filter(pool, tmp_path):
    ds = locodata.compose(1, pool.uri, tmp_path / "s", stair_heights="0.17")
    stairs = ds.select(skill="stair")
    assert set(stairs.episodes["terrain"].to_pylist()) == {"stairs:0.17"}
    assert len(stairs) == 6 and len(ds.select(skill="flat")) == 3
    assert ds.manifest.provenance.parameters["stair_heights"] == [0.17]
    with pytest.raises(SelectionError, match="stair heights"):
        locodata.compose(1, pool.uri, tmp_path / "bad", stair_heights="0.9")


def test_failed_episodes_only_when_asked(tmp_path):
    mixed = make_synthetic_dataset(tmp_path / "mixed", robots=["go1", "stoch3"],
                                   terrains=["flat", "stairs:0.13", "stairs:0.17"],
                                   episodes_per_group=4, length=20, success_rate=0.7, seed=5)
    ok = locodata.compose(4, mixed.uri, tmp_path / "ok", stair_heights="0.13,0.17")
    assert all(ok.episodes["success"].to_pylist())
    everything = locodata.compose(4, mixed.uri, tmp_path / "all", include_failed=True)
    assert len(everything.select(skill="flat")) == 4 == len(everything.select(skill="stair"))
    assert not all(everything.episodes["success"].to_pylist())
    assert len(ok) < len(everything)


def test_episodes_per_group_exact_and_too_many(pool, tmp_path):
    ds = locodata.compose(4, pool.uri, tmp_path / "two", episodes_per_group=2)
    assert len(ds) == 4
    with pytest.raises(SelectionError) as err:
        locodata.compose(4, pool.uri, tmp_path / "many", episodes_per_group=4)
    msg = str(err.value)
    assert "stoch3 × flat: 3 successful episodes, need 4" in msg
    assert "go1 × stair" not in msg  # 6 stair episodes are enough
    assert "--episodes 1" in msg and "\n" not in msg
    assert not (tmp_path / "many").exists()


def test_view_of_a_view_points_at_the_original_pool(pool, tmp_path):
    five = locodata.compose(5, pool.uri, tmp_path / "five", seed=3)
    spec = {"name": "from-five", "flat": ["b2"], "stair": ["aliengo"]}
    sub = locodata.compose(spec, five.uri, tmp_path / "sub", seed=1)
    assert [s.uri for s in sub.manifest.provenance.sources] == [pool.root]
    assert sub.manifest.provenance.parameters["inputs"] == [five.root]
    assert locodata.validate(sub.uri) == []
    for rec, arrays in sub.iter_episodes():
        src = pool.episode(rec["extra"]["source_episode"])
        np.testing.assert_array_equal(arrays["action"], src["action"])
        assert rec["robot_id"] == pool.select(episodes=[rec["extra"]["source_episode"]]
                                              ).robot_ids[0]


def test_pool_given_twice_or_through_a_view_is_not_double_counted(pool, tmp_path):
    five = locodata.compose(5, pool.uri, tmp_path / "five", seed=3)
    ds = locodata.compose(5, [pool.uri, pool.uri, five.uri], tmp_path / "both", seed=3)
    sources = [r["extra"]["source_episode"] for r in ds.episode_rows()]
    assert len(sources) == len(set(sources)) == 18
    assert json.loads(json.dumps(ds.manifest.provenance.parameters["inputs"])) == [
        pool.root, five.root]


def test_unbalanced_compose_takes_every_episode_of_every_cell(pool, tmp_path):
    # go1's stair cell holds 6 episodes (two heights), its flat cell 3: balanced takes 3 each
    spec = {"name": "union", "flat": ["go1"], "stair": ["go1", "b2"]}
    balanced = locodata.compose(spec, pool.uri, tmp_path / "b", stair_heights="0.13,0.17")
    union = locodata.compose(spec, pool.uri, tmp_path / "u", stair_heights="0.13,0.17",
                             balance=False)
    assert balanced.num_episodes == 9 and union.num_episodes == 15
    assert union.manifest.provenance.parameters["episodes_per_group"] is None
    assert locodata.validate(union.uri) == []
