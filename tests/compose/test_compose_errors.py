"""Missing data, changed sources and failed writes: clear one-line errors, nothing half-written."""

from __future__ import annotations

import numpy as np
import pytest

import locodata
from locodata.dataset.synthetic import make_synthetic_dataset, synthetic_episode
from locodata.errors import FormatError, SelectionError
from locodata.format.terrain import TerrainSpec


@pytest.fixture()
def partial_pool(tmp_path):
    """go1 and aliengo on flat and 13 cm stairs only."""
    return make_synthetic_dataset(tmp_path / "partial", robots=["go1", "aliengo"],
                                  terrains=["flat", "stairs:0.13"], episodes_per_group=2,
                                  length=20, seed=1)


def _leftovers(folder):
    return sorted(p.name for p in folder.iterdir() if p.name.startswith("."))


def test_missing_data_names_every_cell_and_the_collect_line(partial_pool, tmp_path):
    out = tmp_path / "setting3"
    with pytest.raises(SelectionError) as err:
        locodata.compose(3, partial_pool.uri, out)
    msg = str(err.value)
    assert "\n" not in msg and msg.startswith("setting 3: missing data, nothing written")
    assert "aliengo × stair: no successful episodes at stairs:0.17" in msg
    assert (f"`locodata collect --robots aliengo --terrains stairs:0.17 --episodes 1"
            f" --out {partial_pool.root}-aliengo-stair`") in msg
    assert "stoch3 × stair: no successful episodes at stairs:0.13, stairs:0.17" in msg
    assert "locodata collect --robots stoch3 --terrains stairs:0.13,stairs:0.17 --episodes 1" in msg
    assert "go1 × flat" not in msg
    assert not out.exists() and _leftovers(tmp_path) == []

    with pytest.raises(SelectionError) as err:
        locodata.compose(3, partial_pool.uri, out, stair_heights="0.13")
    assert "aliengo" not in str(err.value) and "stoch3 × stair" in str(err.value)

    with pytest.raises(SelectionError) as err:
        locodata.compose(1, partial_pool.uri, out, episodes_per_group=2)
    assert "b2 × flat: 0 successful episodes, need 2" in str(err.value)
    assert "--robots b2 --terrains flat --episodes 2" in str(err.value)


def test_failed_episodes_are_reported_as_not_counted(tmp_path):
    failing = make_synthetic_dataset(tmp_path / "failing", robots=["go1"], terrains=["flat"],
                                     episodes_per_group=2, length=20, success_rate=0.0)
    with pytest.raises(SelectionError, match=r"go1 × flat: 0 successful episodes \(2 failed"):
        locodata.compose({"name": "g", "flat": ["go1"]}, failing.uri, tmp_path / "x")
    ds = locodata.compose({"name": "g", "flat": ["go1"]}, failing.uri, tmp_path / "x",
                          include_failed=True)
    assert len(ds) == 2


def _append_episode(path):
    with locodata.DatasetWriter(path, mode="append") as w:
        spec = locodata.robots.get("go1")
        arrays = synthetic_episode(spec, TerrainSpec.parse("flat"), 20, np.random.default_rng(0))
        w.begin_episode(robot_id="go1", terrain="flat", command=arrays["command"][0], seed=1)
        w.add_steps(**arrays)
        w.end_episode(success=True)


def test_changed_source_fails_validate_and_reading(private_pool, tmp_path):
    view = locodata.compose(3, private_pool.uri, tmp_path / "view")
    copy = locodata.compose(3, private_pool.uri, tmp_path / "copy", materialize=True)
    assert locodata.validate(view.uri) == []
    _append_episode(private_pool.root)

    problems = [p for p in locodata.validate(view.uri) if p.severity == "error"]
    assert len(problems) == 1
    assert problems[0].file == "locodata.json"
    assert f"source {private_pool.root} has changed since this view was composed" in \
        problems[0].message
    with pytest.raises(FormatError, match="has changed since this view was composed"):
        locodata.open(view.uri).episode(0)
    with pytest.raises(FormatError, match="has changed since this view was composed"):
        locodata.compose({"name": "again", "flat": ["go1"]}, view.uri, tmp_path / "again")
    assert locodata.validate(copy.uri, deep=True) == []  # a copy is self-contained


def test_missing_source_fails_validate(private_pool, tmp_path):
    import shutil

    view = locodata.compose(4, private_pool.uri, tmp_path / "view")
    shutil.rmtree(private_pool.root)
    problems = locodata.validate(view.uri)
    assert any("unreachable" in p.message for p in problems)


def test_output_rules(pool, tmp_path):
    out = tmp_path / "out"
    first = locodata.compose(4, pool.uri, out, seed=0)
    with pytest.raises(SelectionError, match="exists already"):
        locodata.compose(4, pool.uri, out, seed=1)
    again = locodata.compose(4, pool.uri, out, seed=1, overwrite=True, episodes_per_group=1)
    assert len(again) == 2 and len(first) == 6
    assert _leftovers(tmp_path) == []
    with pytest.raises(SelectionError, match="would replace its source"):
        locodata.compose(4, pool.uri, pool.root, overwrite=True)
    (tmp_path / "empty").mkdir()
    assert len(locodata.compose(4, pool.uri, tmp_path / "empty")) == 6


def test_a_failure_while_writing_leaves_nothing(pool, tmp_path, monkeypatch):
    from locodata.compose import composer

    def boom(root):
        raise OSError("disk full")

    monkeypatch.setattr(composer, "finalize", boom)
    with pytest.raises(OSError, match="disk full"):
        locodata.compose(2, pool.uri, tmp_path / "out")
    assert list(tmp_path.iterdir()) == []


def test_bad_arguments(pool, tmp_path):
    with pytest.raises(SelectionError, match="unknown setting '6'"):
        locodata.compose(6, pool.uri, tmp_path / "x")
    with pytest.raises(SelectionError, match="at least one source"):
        locodata.compose(1, [], tmp_path / "x")
    with pytest.raises(SelectionError, match="must be positive"):
        locodata.compose(1, pool.uri, tmp_path / "x", episodes_per_group=0)
    with pytest.raises(SelectionError, match="non-negative"):
        locodata.compose(1, pool.uri, tmp_path / "x", seed=-1)
    with pytest.raises(FormatError, match="no locodata manifest"):
        locodata.compose(1, tmp_path / "nowhere", tmp_path / "x")
    with pytest.raises(locodata.LocoDataError, match="unknown robot 'robodog'"):
        locodata.compose({"name": "dog", "flat": ["robodog"]}, pool.uri, tmp_path / "x")
