"""Bad LeRobot input and bad mappings: one clear error, exit 1, nothing written at the target."""

from __future__ import annotations

import json
import re
import shutil
from pathlib import Path

import pyarrow as pa
import pyarrow.parquet as pq
import pytest

from locodata.cli import main
from locodata.converters.lerobot import from_lerobot, load_mapping, to_lerobot
from locodata.converters.staging import OutputExistsError
from locodata.dataset.synthetic import make_synthetic_dataset
from locodata.errors import FormatError, LocoDataError

DATA = "data/chunk-000/file-000.parquet"


@pytest.fixture(scope="module")
def export(tmp_path_factory) -> Path:
    root = tmp_path_factory.mktemp("lr")
    ds = make_synthetic_dataset(
        root / "src",
        robots=["go1", "aliengo"],
        terrains=["flat"],
        episodes_per_group=2,
        length=(20, 40),
    )
    return to_lerobot(ds, root / "lr")


@pytest.fixture
def broken(export, tmp_path) -> Path:
    copy = tmp_path / "broken"
    shutil.copytree(export, copy)
    return copy


def _edit_info(root: Path, edit) -> None:
    path = root / "meta/info.json"
    info = json.loads(path.read_text())
    edit(info)
    path.write_text(json.dumps(info))


def expect_clean_failure(src: Path, tmp_path: Path, capsys, match: str) -> str:
    """The CLI exits 1 with one line naming the problem and leaves no output or temp folder."""
    out = tmp_path / "out"
    before = set(tmp_path.iterdir())
    assert main(["convert", str(src), "--from", "lerobot", "--out", str(out)]) == 1
    err = capsys.readouterr().err.strip()
    assert err.startswith("error: ") and "\n" not in err and "Traceback" not in err
    assert match in err, err
    assert not out.exists()
    assert set(tmp_path.iterdir()) == before
    with pytest.raises(LocoDataError):
        from_lerobot(src, out)
    assert set(tmp_path.iterdir()) == before
    return err


def test_truncated_data_file(broken, tmp_path, capsys):
    data = (broken / DATA).read_bytes()
    (broken / DATA).write_bytes(data[: len(data) // 2])
    expect_clean_failure(broken, tmp_path, capsys, f"{DATA}: unreadable data file")


def test_truncated_episode_metadata(broken, tmp_path, capsys):
    path = broken / "meta/episodes/chunk-000/file-000.parquet"
    path.write_bytes(path.read_bytes()[:100])
    expect_clean_failure(broken, tmp_path, capsys, "unreadable episode metadata")


def test_wrong_codebase_version(broken, tmp_path, capsys):
    _edit_info(broken, lambda i: i.update(codebase_version="v2.1"))
    err = expect_clean_failure(broken, tmp_path, capsys, "codebase_version 'v2.1' is not supported")
    assert "convert_dataset_v21_to_v30" in err


@pytest.mark.parametrize(
    ("missing", "match"),
    [
        ("meta/info.json", "not a LeRobot dataset (meta/info.json is missing)"),
        ("meta/tasks.parquet", "meta/tasks.parquet: task table is missing"),
        ("meta/episodes", "no episode metadata files"),
        (DATA, f"{DATA}: data file is missing"),
        ("meta/locodata_episodes.parquet", "locodata episodes table is missing"),
    ],
)
def test_missing_meta_files(broken, tmp_path, capsys, missing, match):
    target = broken / missing
    shutil.rmtree(target) if target.is_dir() else target.unlink()
    expect_clean_failure(broken, tmp_path, capsys, match)


def test_info_shape_disagrees_with_manifest(broken, tmp_path, capsys):
    _edit_info(broken, lambda i: i["features"]["observation.joint_pos"].update(shape=[11]))
    expect_clean_failure(
        broken,
        tmp_path,
        capsys,
        "feature 'observation.joint_pos' has shape [11], the locodata manifest says [12]",
    )


def test_data_column_has_wrong_width(broken, tmp_path, capsys):
    table = pq.read_table(broken / DATA)
    col = table["observation.joint_vel"].combine_chunks()
    narrow = pa.FixedSizeListArray.from_arrays(
        pa.array(col.flatten().to_numpy().reshape(-1, 12)[:, :11].reshape(-1)), 11
    )
    table = table.set_column(
        table.schema.get_field_index("observation.joint_vel"), "observation.joint_vel", narrow
    )
    pq.write_table(table, broken / DATA)
    expect_clean_failure(
        broken, tmp_path, capsys, "column 'observation.joint_vel' does not have shape [12]"
    )


def test_index_is_not_the_global_row(broken, tmp_path, capsys):
    table = pq.read_table(broken / DATA)
    index = table["index"].to_numpy().copy()
    index[5] = 0
    table = table.set_column(table.schema.get_field_index("index"), "index", pa.array(index))
    pq.write_table(table, broken / DATA)
    expect_clean_failure(broken, tmp_path, capsys, "column 'index' is not the global row number")


def test_total_frames_mismatch(broken, tmp_path, capsys):
    _edit_info(broken, lambda i: i.update(total_frames=i["total_frames"] + 1))
    expect_clean_failure(broken, tmp_path, capsys, "info.json says total_frames=")


def test_plain_dataset_without_mapping(broken, tmp_path, capsys):
    (broken / "meta/locodata.json").unlink()
    expect_clean_failure(broken, tmp_path, capsys, "pass a mapping file (--mapping FILE)")


def test_mapping_errors_list_everything_missing(export, tmp_path, capsys):
    mapping = tmp_path / "map.yaml"
    mapping.write_text(
        "features:\n  joint_pos: observation.joint_pos[0:10]\n"
        "  action: observation.qpos\n  command: [0.5, 0]\n"
    )
    out = tmp_path / "out"
    assert (
        main(
            [
                "convert",
                str(export),
                "--from",
                "lerobot",
                "--out",
                str(out),
                "--mapping",
                str(mapping),
            ]
        )
        == 1
    )
    err = capsys.readouterr().err
    for part in (
        "missing required feature(s) joint_vel, projected_gravity, base_ang_vel",
        "missing 'robot'",
        "'observation.joint_pos' gives 10 values, joint_pos needs 12",
        "key 'observation.qpos' is not in the dataset",
        "features.command: constant has 2 values, needs 3",
        "the dataset has: observation.state[57], action[12]",
    ):
        assert part in err, part
    assert not out.exists()


@pytest.mark.parametrize(
    ("text", "match"),
    [
        ("robot: go1\nfeatures: [1, 2]\n", "'features' must map"),
        (
            "robot: go1\nfeatures:\n  joint_angles: action\n",
            "unknown locodata feature(s) joint_angles",
        ),
        ("robot: go1\nfeatures: {}\nterrains: flat\n", "unknown key(s) terrains"),
        ("robot: go1\nfeatures:\n  action: 'action[a:b]'\n", "use 'key', 'key[a:b]'"),
        ("robot: go1\nfeatures:\n  action: 'action[1:2:3]'\n", "bad element selection"),
        ("robot: go1\nterrain: 'stairs:9'\nfeatures: {}\n", "step height"),
        ("robot: [go1\n", "not valid YAML"),
    ],
)
def test_malformed_mapping_files(tmp_path, text, match):
    path = tmp_path / "map.yaml"
    path.write_text(text)
    with pytest.raises(LocoDataError, match=re.escape(match)):
        load_mapping(path)


def test_unknown_robot_in_mapping(export, tmp_path):
    mapping = {
        "robot": "no-such-robot",
        "features": {
            "joint_pos": "observation.joint_pos",
            "joint_vel": "observation.joint_vel",
            "projected_gravity": "observation.projected_gravity",
            "base_ang_vel": "observation.base_ang_vel",
            "command": "observation.command",
            "action": "action",
        },
    }
    with pytest.raises(LocoDataError, match="no-such-robot"):
        from_lerobot(export, tmp_path / "out", mapping=mapping)
    assert not (tmp_path / "out").exists()


def test_export_refuses_existing_target_and_cleans_up_on_failure(export, tmp_path, monkeypatch):
    src = tmp_path / "src"
    ds = make_synthetic_dataset(
        src, robots=["go1"], terrains=["flat"], episodes_per_group=1, length=20
    )
    (tmp_path / "taken").mkdir()
    (tmp_path / "taken" / "keep.txt").write_text("x")
    with pytest.raises(OutputExistsError, match="exists and is not empty"):
        to_lerobot(ds, tmp_path / "taken")
    assert (tmp_path / "taken" / "keep.txt").exists()

    from locodata.converters.lerobot import exporter as lerobot_export

    def boom(self, *args, **kwargs):
        raise FormatError("disk full (simulated)")

    monkeypatch.setattr(lerobot_export._Exporter, "write_meta", boom)
    before = set(tmp_path.iterdir())
    with pytest.raises(FormatError, match="simulated"):
        to_lerobot(ds, tmp_path / "new")
    with pytest.raises(FormatError, match="simulated"):
        to_lerobot(ds, tmp_path / "taken", overwrite=True)
    assert set(tmp_path.iterdir()) == before
    assert (tmp_path / "taken" / "keep.txt").read_text() == "x"
    monkeypatch.undo()
    to_lerobot(ds, tmp_path / "taken", overwrite=True)
    assert not (tmp_path / "taken" / "keep.txt").exists()
    assert (tmp_path / "taken" / "meta/info.json").exists()


def test_export_of_an_empty_selection(tmp_path):
    ds = make_synthetic_dataset(
        tmp_path / "src", robots=["go1"], terrains=["flat"], episodes_per_group=1, length=20
    )
    with pytest.raises(FormatError, match="no episodes"):
        to_lerobot(ds.select(robot="b2"), tmp_path / "out")
    assert not (tmp_path / "out").exists()
