"""``locodata validate --deep`` re-derives stats.json and compares every entry; ``--replay N``
re-simulates sim episodes from their seed and applied actions; every problem is reported in
one run, one line each."""

from __future__ import annotations

import json
import shutil

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
import pytest
from rel_fuzz import rehash_in_manifest
from rel_mutate import table_bytes

import locodata
from locodata.cli import main


@pytest.fixture()
def damaged(dataset_template, tmp_path):
    root = tmp_path / "ds"
    shutil.copytree(dataset_template.root, root)
    return root


def resign_json(root, rel, edit):
    path = root / rel
    doc = json.loads(path.read_text())
    edit(doc)
    data = json.dumps(doc).encode()
    path.write_bytes(data)
    rehash_in_manifest(root, rel, data)


def resign_table(root, rel, edit):
    path = root / rel
    table = pq.read_table(path)
    data = table_bytes(edit(table).replace_schema_metadata(table.schema.metadata))
    path.write_bytes(data)
    rehash_in_manifest(root, rel, data)


def set_value(table: pa.Table, column: str, row: int, col: int, value: float) -> pa.Table:
    values = table[column].to_pylist()
    values[row] = list(values[row])
    values[row][col] = value
    i = table.schema.get_field_index(column)
    return table.set_column(i, table.schema.field(i), pa.array(values, table.schema.field(i).type))


def errors(problems):
    return [p for p in problems if p.severity == "error"]


def test_deep_compares_every_stats_entry(damaged):
    robot = sorted(json.loads((damaged / "locodata.json").read_text())["robots"])[0]

    def edit(doc):
        doc["per_robot"][robot]["joint_vel"]["q99"][3] += 0.5
        doc["derived"]["joint_pos_rel"]["std"][0] *= 2
        doc["global"]["action"]["count"] += 1

    resign_json(damaged, "stats.json", edit)
    assert not errors(locodata.validate(damaged))  # shallow: the checksum matches
    found = [str(p) for p in errors(locodata.validate(damaged, deep=True))]
    assert any(f"per_robot.{robot}" in p and "q99" in p and "joint_vel" in p for p in found), found
    assert any("derived" in p and "std" in p and "joint_pos_rel" in p for p in found), found
    assert any("global" in p and "count" in p and "action" in p for p in found), found


def test_every_problem_in_one_run(damaged, capsys):
    resign_json(damaged, "stats.json",
                lambda d: d["global"]["joint_pos"]["mean"].__setitem__(0, 9.0))
    resign_table(damaged, "episodes.parquet", lambda t: t.set_column(
        t.schema.get_field_index("perturbation"), "perturbation",
        pa.array(["[not json"] + t["perturbation"].to_pylist()[1:], pa.string())))
    shard = json.loads((damaged / "locodata.json").read_text())["shards"][1]["path"]
    resign_table(damaged, shard, lambda t: set_value(t, "joint_vel", 2, 5, float("nan")))
    (damaged / "data" / ".shard-00099.parquet.abc.tmp").write_bytes(b"left over")
    problems = locodata.validate(damaged, deep=True)
    text = [str(p) for p in problems]
    assert any("stats.json" in p and "mean differs" in p for p in text), text
    assert any("'perturbation' is not a JSON object" in p for p in text), text
    assert any(shard in p and "non-finite" in p for p in text), text
    assert any(".tmp" in p and "not listed" in p for p in text), text
    assert main(["validate", str(damaged), "--deep"]) == 1
    out = capsys.readouterr()
    lines = [ln for ln in (out.err + out.out).splitlines() if ln.strip()]
    assert len(lines) == len(problems) and all(ln.startswith(("ERROR", "WARNING"))
                                               for ln in lines), lines


@pytest.fixture(scope="module")
def sim_pool(tmp_path_factory):
    root = tmp_path_factory.mktemp("replay") / "pool"
    assert main(["collect", "--robots", "go1", "--terrains", "flat", "--episodes", "3",
                 "--seconds", "5", "--pushes", "--seed", "2", "--out", str(root)]) == 0
    return root


def test_replay_reproduces_collected_episodes(sim_pool, capsys):
    capsys.readouterr()
    assert main(["validate", str(sim_pool), "--replay", "3"]) == 0, capsys.readouterr()
    assert "ok:" in capsys.readouterr().out
    pushes = [json.loads(p)["pushes"] for p in locodata.open(sim_pool).episodes["perturbation"]
              .to_pylist()]
    assert any(pushes)  # the replay had pushes to reproduce


def test_replay_reports_a_tampered_episode(sim_pool, tmp_path, capsys):
    from locodata.sim.replay import check_replay

    root = tmp_path / "tampered"
    shutil.copytree(sim_pool, root)
    ds = locodata.open(root)
    rec = ds.episode_rows()[1]
    shard = ds.manifest.shards[rec["shard"]].path
    row = rec["row_offset"] + 40
    resign_table(root, shard, lambda t: set_value(
        t, "joint_pos", row, 0, float(np.float32(t["joint_pos"][row].as_py()[0] + 1e-3))))
    assert not errors(locodata.validate(root))  # consistent files: only a replay can tell
    problems = check_replay(root, episodes=3)
    assert [p.episode for p in problems] == [rec["episode_index"]], problems
    assert "diverges at frame 40: joint_pos" in problems[0].message
    assert main(["validate", str(root), "--replay", "3"]) == 1
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "diverges at frame 40" in err[0], err


def test_replay_of_a_dataset_without_sim_episodes_warns(dataset_template):
    from locodata.sim.replay import check_replay

    rows = locodata.open(dataset_template.root).episode_rows()
    assert all(not r["perturbation"] for r in rows)
    problems = check_replay(dataset_template.root, episodes=2)
    assert [p.severity for p in problems] == ["warning"]
