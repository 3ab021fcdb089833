"""Every validation rule, triggered by a dataset crafted to break exactly that rule."""

from __future__ import annotations

import json

import numpy as np
import pyarrow as pa
import pyarrow.compute as pc
import pytest
from core_helpers import (
    copy_dataset,
    episode_arrays,
    errors,
    rewrite_episodes,
    rewrite_manifest,
    rewrite_shard,
    set_column,
    warnings_of,
)

import locodata
from locodata.errors import FormatError, VersionError
from locodata.format.files import sha256_bytes, sha256_file


@pytest.fixture()
def bad(pool, tmp_path):
    """A private copy of the pool to break."""
    return copy_dataset(pool, tmp_path / "bad")


def only_error(problems, needle, *, file=None):
    """The single error whose message contains ``needle`` (and its file, when given)."""
    hits = [p for p in errors(problems) if needle in p.message and (file is None or p.file == file)]
    assert hits, f"no error containing {needle!r} in {[str(p) for p in problems]}"
    return hits[0]


def test_pool_is_clean(pool):
    assert locodata.validate(pool) == []


# ---------------------------------------------------------------------------- manifest
def test_schema_violation_names_the_field(bad):
    rewrite_manifest(bad, lambda m: m.__setitem__("fps", "fast"))
    p = only_error(locodata.validate(bad), "fps")
    assert p.file == "locodata.json"
    with pytest.raises(FormatError, match="fps"):
        locodata.open(bad)


def test_unknown_manifest_field_and_missing_field(bad):
    rewrite_manifest(bad, lambda m: m.__setitem__("surprise", 1))
    only_error(locodata.validate(bad), "surprise")
    rewrite_manifest(bad, lambda m: (m.pop("surprise"), m.pop("counts")))
    only_error(locodata.validate(bad), "counts")


def test_not_json_and_not_locodata(bad):
    (bad / "locodata.json").write_bytes(b"\x00\xffnot json")
    only_error(locodata.validate(bad), "not valid JSON")
    (bad / "locodata.json").write_text(json.dumps({"format": "lerobot"}))
    only_error(locodata.validate(bad), "not a locodata manifest")


def test_missing_manifest(tmp_path):
    (tmp_path / "empty").mkdir()
    only_error(locodata.validate(tmp_path / "empty"), "not a locodata dataset")


def test_newer_major_version_is_refused_clearly(bad):
    rewrite_manifest(bad, lambda m: m.__setitem__("format_version", "2.0"))
    p = only_error(locodata.validate(bad), "newer")
    assert "format_version 2.0 is newer than this locodata supports (1.1)" in p.message
    with pytest.raises(VersionError, match=r"2\.0 is newer .* upgrade locodata"):
        locodata.open(bad)


def test_newer_minor_version_is_read_ignoring_new_fields(bad):
    def mutate(m):
        m["format_version"] = "1.3"
        m["hologram"] = {"a": 1}
        m["robots"]["go1"]["paint"] = "red"
        m["features"]["joint_pos"]["calibration"] = [0.1]
        m["shards"][0]["compression"] = "zstd"
    rewrite_manifest(bad, mutate)
    problems = locodata.validate(bad)
    assert not errors(problems)
    (p,) = warnings_of(problems)
    assert "format_version 1.3 is newer than this locodata (1.1)" in p.message
    for field in ("hologram", "robots.go1.paint", "features.joint_pos.calibration",
                  "shards[0].compression"):
        assert field in p.message
    ds = locodata.open(bad)
    assert ds.manifest.format_version == "1.3" and ds.num_episodes == 16


def test_open_warns_on_a_newer_minor_and_a_writer_refuses_to_drop_its_fields(bad):
    def mutate(m):
        m["format_version"] = "1.3"
        m["hologram"] = {"a": 1}
    rewrite_manifest(bad, mutate)
    with pytest.warns(RuntimeWarning, match=r"format_version 1\.3 is newer .*: hologram"):
        locodata.open(bad)
    before = (bad / "locodata.json").read_bytes()
    with pytest.raises(locodata.WriterError, match=r"1\.3 is newer .* would drop the fields"):
        locodata.DatasetWriter(bad, mode="append")
    assert (bad / "locodata.json").read_bytes() == before


@pytest.mark.parametrize("path", ["../outside.parquet", "/etc/passwd", "data/../../x.parquet",
                                  "~/x.parquet", "s3://bucket/x.parquet", "data\\x.parquet"])
def test_shard_path_escaping_the_dataset(bad, path):
    rewrite_manifest(bad, lambda m: m["shards"][0].__setitem__("path", path))
    p = only_error(locodata.validate(bad), "leaves the dataset")
    assert path in p.message
    with pytest.raises(FormatError, match="leaves the dataset"):
        locodata.open(bad)


def test_episodes_and_stats_paths_escaping(bad):
    rewrite_manifest(bad, lambda m: m["episodes_file"].__setitem__("path", "../episodes.parquet"))
    only_error(locodata.validate(bad), "leaves the dataset")
    rewrite_manifest(bad, lambda m: (m["episodes_file"].__setitem__("path", "episodes.parquet"),
                                     m["stats"].__setitem__("path", "/tmp/stats.json")))
    only_error(locodata.validate(bad), "leaves the dataset")


def test_robot_model_path_escaping(bad):
    def mutate(m):
        m["robots"]["go1"]["model"] = {"kind": "mjcf", "path": "/home/me/go1.xml"}
    rewrite_manifest(bad, mutate)
    only_error(locodata.validate(bad), "leaves the dataset")


def test_robot_key_must_match_its_spec(bad):
    rewrite_manifest(bad, lambda m: m["robots"]["go1"].__setitem__("id", "a1"))
    only_error(locodata.validate(bad), "holds the spec of robot 'a1'")


def test_required_feature_missing_or_reshaped(bad):
    rewrite_manifest(bad, lambda m: m["features"].pop("command"))
    only_error(locodata.validate(bad), "required feature 'command' is missing")
    rewrite_manifest(bad, lambda m: m["features"].__setitem__(
        "command", {"dtype": "float32", "shape": [2], "kind": "observation"}))
    assert any("required feature 'command' is float32[2]" in p.message
               for p in errors(locodata.validate(bad)))


# ------------------------------------------------------------------------ episodes table
def test_undefined_robot(bad):
    rewrite_episodes(bad, lambda t: set_column(t, "robot_id",
                                               ["ghost"] + t["robot_id"].to_pylist()[1:]))
    p = only_error(locodata.validate(bad), "robot 'ghost' is not defined")
    assert p.file == "episodes.parquet" and p.episode == 0


def test_episode_count_differs_from_manifest(bad):
    rewrite_manifest(bad, lambda m: m["counts"].update(episodes=m["counts"]["episodes"] + 1))
    only_error(locodata.validate(bad), "the manifest says")


def test_frame_count_differs_from_manifest(bad):
    rewrite_manifest(bad, lambda m: m["counts"].__setitem__("frames", m["counts"]["frames"] - 1))
    only_error(locodata.validate(bad), "lengths sum to")


def test_duplicate_and_unsorted_episode_index(bad):
    rewrite_episodes(bad, lambda t: set_column(t, "episode_index",
                                               [1, 0] + t["episode_index"].to_pylist()[2:]))
    only_error(locodata.validate(bad), "not sorted")
    rewrite_episodes(bad, lambda t: set_column(t, "episode_index",
                                               [0, 0] + t["episode_index"].to_pylist()[2:]))
    only_error(locodata.validate(bad), "not unique")


def test_bad_json_column(bad):
    rewrite_episodes(bad, lambda t: set_column(t, "perturbation", ["[1, 2]"] + [
        "{}"] * (len(t) - 1)))
    p = only_error(locodata.validate(bad), "'perturbation' is not a JSON object")
    assert p.column == "perturbation" and p.episode == 0


def test_episode_past_the_end_of_its_shard(bad):
    rewrite_episodes(bad, lambda t: set_column(t, "row_offset",
                                               [10**6] + t["row_offset"].to_pylist()[1:]))
    only_error(locodata.validate(bad), "extends past the end of its shard")


def test_modified_episodes_table_is_an_error_when_not_recoverable(bad):
    # change a value and leave the manifest's checksum stale, then remove what recovery needs
    rewrite_episodes(bad, lambda t: set_column(t, "success", [not v for v in
                                                              t["success"].to_pylist()]),
                     fix_manifest=False)
    problems = locodata.validate(bad)
    assert not errors(problems)  # the shards still hold the committed records
    assert any("sha256 does not match" in p.message and "recovered" in p.message
               for p in warnings_of(problems))
    rewrite_shard(bad, 0, lambda t: t, keep_metadata=False)
    only_error(locodata.validate(bad), "sha256 does not match the manifest",
               file="episodes.parquet")


# ---------------------------------------------------------------------------------- shards
def test_shard_checksum(bad):
    shard = bad / "data" / sorted(p.name for p in (bad / "data").iterdir())[0]
    data = bytearray(shard.read_bytes())
    data[len(data) // 2] ^= 0xFF
    shard.write_bytes(bytes(data))
    p = only_error(locodata.validate(bad), "sha256 does not match the manifest")
    assert p.file.startswith("data/shard-")


def test_shard_missing(bad):
    obj = json.loads((bad / "locodata.json").read_text())
    (bad / obj["shards"][0]["path"]).unlink()
    only_error(locodata.validate(bad), "missing", file=obj["shards"][0]["path"])
    with pytest.raises(FormatError, match="missing"):
        locodata.open(bad).episode(0)


def test_shard_byte_size(bad):
    rewrite_manifest(bad, lambda m: m["shards"][0].update(bytes=m["shards"][0]["bytes"] + 7))
    only_error(locodata.validate(bad), "bytes, the manifest says")


def test_shard_row_count(bad):
    # drop the last row of the shard; the manifest keeps the old row count
    rewrite_shard(bad, 0, lambda t: t.slice(0, len(t) - 1), fix_manifest=False)
    rewrite_manifest(bad, lambda m: m["shards"][0].update(
        bytes=(bad / m["shards"][0]["path"]).stat().st_size,
        sha256=sha256_file(bad / m["shards"][0]["path"])))
    only_error(locodata.validate(bad), "rows, the manifest says")


def test_shard_rows_not_covered_by_episodes(bad):
    rewrite_shard(bad, 0, lambda t: pa.concat_tables([t, t.slice(len(t) - 1, 1)]))
    only_error(locodata.validate(bad), "episodes cover")


def test_contiguity(bad):
    def swap(t):
        ep = t["episode_index"].to_numpy().copy()
        ep[ep == ep[0]] = ep[-1]  # the first episode's rows now claim to be the last one's
        return set_column(t, "episode_index", ep)
    rewrite_shard(bad, 0, swap)
    p = only_error(locodata.validate(bad), "not contiguous rows of this episode")
    assert p.column == "episode_index" and p.episode is not None


def test_frame_index(bad):
    rewrite_shard(bad, 0, lambda t: set_column(t, "frame_index",
                                               pc.add(t["frame_index"], 1).to_numpy()))
    p = only_error(locodata.validate(bad), "frame_index is not 0..")
    assert p.column == "frame_index"


def test_timestamps(bad):
    rewrite_shard(bad, 0, lambda t: set_column(t, "timestamp",
                                               t["timestamp"].to_numpy() * 2.0))
    p = only_error(locodata.validate(bad), "timestamps are not frame_index / fps")
    assert p.column == "timestamp"


@pytest.mark.parametrize("value", [np.nan, np.inf, -np.inf])
def test_non_finite_values(bad, value):
    def poison(t):
        jv = t["joint_vel"].combine_chunks()
        flat = jv.values.to_numpy().copy()
        flat[7 * 12 + 3] = value
        arr = pa.FixedSizeListArray.from_arrays(pa.array(flat), 12)
        return t.set_column(t.schema.get_field_index("joint_vel"), t.schema.field("joint_vel"), arr)
    rewrite_shard(bad, 0, poison)
    p = only_error(locodata.validate(bad), "non-finite value at row 7")
    assert p.column == "joint_vel"


def test_shapes(bad):
    def narrow(t):
        jp = t["joint_pos"].combine_chunks().values.to_numpy().reshape(-1, 12)[:, :11].ravel()
        arr = pa.FixedSizeListArray.from_arrays(pa.array(jp), 11)
        return t.set_column(t.schema.get_field_index("joint_pos"),
                            pa.field("joint_pos", arr.type, nullable=False), arr)
    rewrite_shard(bad, 0, narrow)
    p = only_error(locodata.validate(bad), "expected fixed_size_list")
    assert p.column == "joint_pos" and "shape [12]" in p.message


def test_missing_column(bad):
    rewrite_shard(bad, 0, lambda t: t.drop_columns(["base_ang_vel"]))
    p = only_error(locodata.validate(bad), "missing column")
    assert p.column == "base_ang_vel"


def test_terminal_flags_warning(bad):
    rewrite_shard(bad, 0, lambda t: set_column(t, "truncated", np.zeros(len(t), bool)))
    problems = locodata.validate(bad)
    assert any("last frame only" in p.message for p in warnings_of(problems))


def test_unlisted_shard_is_a_warning(bad):
    (bad / "data" / "shard-99999.parquet").write_bytes(b"junk")
    problems = locodata.validate(bad)
    assert not errors(problems)
    assert [p.file for p in warnings_of(problems)] == ["data/shard-99999.parquet"]


# ---------------------------------------------------------------------------------- stats
def test_stale_stats_warning(pool, tmp_path):
    root = copy_dataset(pool, tmp_path / "stale")
    with locodata.DatasetWriter(root, mode="append", compute_stats=False) as w:
        w.begin_episode(robot_id="go1", terrain="flat", seed=1)
        w.add_steps(**episode_arrays(1, 12))
        w.end_episode(success=True)
    problems = locodata.validate(root)
    assert not errors(problems)
    (p,) = warnings_of(problems)
    assert p.file == "stats.json" and "stale" in p.message
    with pytest.warns(RuntimeWarning, match="stale"):
        assert locodata.open(root).stats is not None


def test_stats_checksum_and_missing(bad):
    (bad / "stats.json").write_text((bad / "stats.json").read_text().replace("0", "1", 1))
    only_error(locodata.validate(bad), "sha256 does not match", file="stats.json")
    (bad / "stats.json").unlink()
    only_error(locodata.validate(bad), "missing", file="stats.json")


def test_deep_rederives_stats(bad):
    stats = json.loads((bad / "stats.json").read_text())
    stats["global"]["joint_pos"]["mean"][0] += 1.0
    data = json.dumps(stats).encode()
    (bad / "stats.json").write_bytes(data)
    rewrite_manifest(bad, lambda m: m["stats"].__setitem__("sha256", sha256_bytes(data)))
    assert not errors(locodata.validate(bad))
    p = only_error(locodata.validate(bad, deep=True), "stored mean differs")
    assert p.column == "joint_pos"


# --------------------------------------------------------------------------- robustness
@pytest.mark.parametrize("garbage", [b"", b"PAR1garbagePAR1", b"\x00" * 64])
def test_garbage_files_never_crash(bad, garbage):
    for name in ("episodes.parquet", "stats.json"):
        (bad / name).write_bytes(garbage)
    for shard in (bad / "data").iterdir():
        shard.write_bytes(garbage)
    problems = locodata.validate(bad)
    assert errors(problems)
    assert not any("validation stopped early" in p.message for p in problems)


def test_every_problem_in_one_run(bad):
    rewrite_shard(bad, 0, lambda t: set_column(t, "timestamp", t["timestamp"].to_numpy() + 1))
    rewrite_manifest(bad, lambda m: m["robots"]["go1"].__setitem__("id", "a1"))
    messages = " | ".join(p.message for p in errors(locodata.validate(bad)))
    assert "timestamps" in messages and "holds the spec" in messages


@pytest.mark.parametrize("edit, needle", [
    (lambda m: m["features"]["joint_pos"].update(unit="deg", kind="info"),
     "required feature 'joint_pos' is float32[12] in 'deg', kind 'info'"),
    (lambda m: m["features"].__setitem__("height_scan", {
        "dtype": "float32", "shape": [6], "unit": "m", "kind": "observation"}),
     "standard feature 'height_scan' has no grid"),
    (lambda m: m["features"].__setitem__("height_scan", {
        "dtype": "float32", "shape": [6], "unit": "m", "kind": "privileged",
        "grid": {"x_min": 0.0, "x_max": 0.2, "y_min": -0.1, "y_max": 0.0, "spacing": 0.1}}),
     "standard feature 'height_scan' is float32[6] in 'm', kind 'privileged'"),
    (lambda m: m["features"].__setitem__("base_lin_vel", {
        "dtype": "float64", "shape": [5], "unit": "km/h", "kind": "privileged"}),
     "standard feature 'base_lin_vel' is float64[5]"),
    (lambda m: m["features"].__setitem__("foot_contact", {
        "dtype": "bool", "shape": [4], "unit": "1", "kind": "privileged"}),
     "standard feature 'foot_contact' is bool[4]"),
])
def test_standard_features_keep_their_definition(bad, edit, needle):
    rewrite_manifest(bad, edit)
    only_error(locodata.validate(bad), needle, file="locodata.json")


def test_a_scan_grid_must_match_the_feature_width(bad):
    grid = {"x_min": 0.0, "x_max": 0.3, "y_min": 0.0, "y_max": 0.1, "spacing": 0.1}  # 4 x 2
    rewrite_manifest(bad, lambda m: m["features"].__setitem__("height_scan", {
        "dtype": "float32", "shape": [6], "unit": "m", "kind": "observation", "grid": grid}))
    problems = locodata.validate(bad)
    assert any("4 x 2 scan grid has 8 points for 6 values" in p.message for p in errors(problems))


def test_wrong_length_names_and_non_json_numbers_are_refused(bad):
    rewrite_manifest(bad, lambda m: m["features"]["joint_vel"].__setitem__("names", ["a"] * 11))
    problems = locodata.validate(bad)
    assert any("11 names for 12 values" in p.message for p in errors(problems))
    with pytest.raises(FormatError, match="11 names for 12 values"):
        locodata.open(bad)
    rewrite_manifest(bad, lambda m: m["features"]["joint_vel"].__setitem__("names", None))
    robot = sorted(json.loads((bad / "locodata.json").read_text())["robots"])[0]
    rewrite_manifest(bad, lambda m: m["robots"][robot].__setitem__("kp", float("nan")))
    assert "NaN" in (bad / "locodata.json").read_text()
    with pytest.raises(FormatError, match="NaN is not a JSON number"):
        locodata.open(bad)


def test_episode_rows_follow_the_spec(bad):
    def edit(table):
        index = table["episode_index"].to_pylist()
        index[0] = -1
        terrain = table["terrain"].to_pylist()
        terrain[1] = "bogus:!!"
        table = table.set_column(table.column_names.index("episode_index"), "episode_index",
                                 pa.array(index, pa.int64()))
        return table.set_column(table.column_names.index("terrain"), "terrain",
                                pa.array(terrain, pa.string()))
    rewrite_episodes(bad, edit)
    problems = errors(locodata.validate(bad))
    assert any("episode_index -1 is negative" in p.message for p in problems)
    assert any("terrain 'bogus:!!' is not a terrain string" in p.message for p in problems)


def test_roles_cover_every_robot_with_episodes(bad):
    def edit(m):
        robots = sorted(m["robots"])
        m["roles"] = {robots[0]: "FO"}
    rewrite_manifest(bad, edit)
    only_error(locodata.validate(bad), "roles give no role to robot(s) with episodes")


def test_termination_agrees_with_the_last_frames_flags(bad):
    ds = locodata.open(bad)
    last = ds.episode(int(ds.episode_indices[0]), ["terminated", "truncated"])
    assert last["truncated"][-1] and not last["terminated"][-1]  # a time-limit episode
    assert not errors(locodata.validate(bad))

    def fall(table):
        why = table["termination"].to_pylist()
        why[0] = "fall"
        return table.set_column(table.column_names.index("termination"), "termination",
                                pa.array(why, pa.string()))
    rewrite_episodes(bad, fall)
    only_error(locodata.validate(bad), "ended by 'fall' (a terminal condition) is flagged"
                                       " truncated")


@pytest.mark.parametrize("version", [None, "1", "1.00", "01.0", "1.0.0", "0.9", 1.0])
def test_format_version_must_be_stated_as_major_minor(bad, version):
    def edit(m):
        if version is None:
            m.pop("format_version")
        else:
            m["format_version"] = version
    rewrite_manifest(bad, edit)
    with pytest.raises(FormatError, match="format_version"):
        locodata.open(bad)
    assert errors(locodata.validate(bad))
