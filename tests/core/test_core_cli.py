"""The core CLI: robots, info and validate (one line per problem, exit 1, never a traceback)."""

from __future__ import annotations

import json
import shutil
import subprocess
import sys
from pathlib import Path

import pytest
from core_helpers import copy_dataset, rewrite_manifest, rewrite_shard, set_column

import locodata
from locodata.cli import main

INFO_KEYS = {"format_version", "episodes", "frames", "fps", "robots", "groups", "roles"}
GROUP_KEYS = {"robot", "terrain", "skill", "episodes", "frames", "success_rate"}


def run(capsys, *argv):
    code = main(list(argv))
    out, err = capsys.readouterr()
    return code, out, err


def test_robots_json(capsys):
    code, out, _ = run(capsys, "robots", "--json")
    assert code == 0
    robots = json.loads(out)
    ids = [r["id"] for r in robots]
    assert ids[:9] == ["a1", "go1", "aliengo", "stoch3", "b1", "b2", "stoch5", "lite3", "x30"]
    go1 = next(r for r in robots if r["id"] == "go1")
    assert go1["mass"] == 13 and go1["thigh_length"] == 0.22 and len(go1["kp"]) == 12
    locodata.format.models.RobotSpec.model_validate(go1)


def test_robots_table(capsys):
    code, out, _ = run(capsys, "robots")
    assert code == 0 and "Aliengo" in out and "Stoch5" in out


def test_info_json(pool, capsys):
    code, out, _ = run(capsys, "info", str(pool), "--json")
    assert code == 0
    info = json.loads(out)
    assert INFO_KEYS <= set(info)
    ds = locodata.open(pool)
    assert info["format_version"] == "1.1" and info["fps"] == 50
    assert info["episodes"] == ds.num_episodes and info["frames"] == ds.num_frames
    assert info["robots"] == sorted(ds.robots) and info["roles"] is None
    assert len(info["groups"]) == 8
    for g in info["groups"]:
        assert set(g) >= GROUP_KEYS and g["episodes"] == 2 and g["success_rate"] == 1.0
    assert sum(g["frames"] for g in info["groups"]) == ds.num_frames


def test_info_counts_success_and_roles(pool, tmp_path, capsys):
    root = copy_dataset(pool, tmp_path / "roles")
    rewrite_manifest(root, lambda m: m.update(roles={"go1": "FS", "b2": "ZS"}, setting="3"))
    code, out, _ = run(capsys, "info", str(root), "--json")
    info = json.loads(out)
    assert info["roles"] == {"go1": "FS", "b2": "ZS"} and info["setting"] == "3"
    code, out, _ = run(capsys, "info", str(root))
    assert code == 0 and "roles" in out and "stairs:0.13" in out


def test_validate_clean(pool, capsys):
    code, out, err = run(capsys, "validate", str(pool))
    assert code == 0 and out.startswith("ok: ") and err == ""
    code, out, _ = run(capsys, "validate", str(pool), "--json")
    assert code == 0 and json.loads(out) == {"ok": True, "problems": []}


def test_validate_bad_dataset_one_line_per_problem(pool, tmp_path, capsys):
    root = copy_dataset(pool, tmp_path / "bad")
    rewrite_shard(root, 0, lambda t: set_column(t, "timestamp", t["timestamp"].to_numpy() * 3))
    rewrite_manifest(root, lambda m: m["robots"]["go1"].__setitem__("id", "a1"))
    code, out, err = run(capsys, "validate", str(root))
    assert code == 1
    lines = err.strip().splitlines()
    assert len(lines) == len(locodata.validate(root)) >= 2
    assert all(line.startswith(("ERROR ", "WARNING ")) for line in lines)
    assert any(line.startswith("ERROR data/shard-") and "column timestamp" in line
               and "episode " in line for line in lines)
    code, out, _ = run(capsys, "validate", str(root), "--json")
    report = json.loads(out)
    assert code == 1 and report["ok"] is False and len(report["problems"]) == len(lines)


def damaged(pool, tmp_path, damage):
    root = copy_dataset(pool, tmp_path / "bad")
    if damage == "no manifest":
        (root / "locodata.json").unlink()
    elif damage == "garbage manifest":
        (root / "locodata.json").write_bytes(b"\x89PNG\r\n")
    elif damage == "newer version":
        rewrite_manifest(root, lambda m: m.__setitem__("format_version", "3.1"))
    elif damage == "garbage shards":
        for shard in (root / "data").iterdir():
            shard.write_bytes(b"PAR1" + b"\x00" * 100)
    elif damage == "garbage episodes":
        (root / "episodes.parquet").write_bytes(b"PAR1PAR1")
        (root / "data" / next((root / "data").iterdir()).name).write_bytes(b"")
    else:
        root = root / "locodata.json"
    return root


DAMAGES = ["no manifest", "garbage manifest", "newer version", "garbage shards",
           "garbage episodes", "not a directory"]


@pytest.mark.parametrize("damage", DAMAGES)
def test_bad_data_gives_lines_not_tracebacks(pool, tmp_path, capsys, damage):
    root = damaged(pool, tmp_path, damage)
    code, out, err = run(capsys, "validate", str(root))  # an escaping exception fails the test
    assert code == 1 and err.strip()
    assert all(line.startswith(("ERROR ", "WARNING ")) for line in err.strip().splitlines())
    if damage == "newer version":
        assert "format_version 3.1 is newer than this locodata supports (1.1)" in err
    code, out, err = run(capsys, "info", str(root))
    if damage == "garbage shards":  # info reads only the manifest and the episodes table
        assert code == 0
    else:
        assert code == 1 and err.startswith("error: ") and len(err.strip().splitlines()) == 1


def test_installed_entry_point(pool, tmp_path):
    exe = shutil.which("locodata") or str(Path(sys.executable).with_name("locodata"))
    proc = subprocess.run([exe, "info", str(pool), "--json"], capture_output=True, text=True,
                          timeout=120)
    assert proc.returncode == 0, proc.stderr
    assert INFO_KEYS <= set(json.loads(proc.stdout))
    root = damaged(pool, tmp_path, "garbage shards")
    proc = subprocess.run([exe, "validate", str(root)], capture_output=True, text=True,
                          timeout=120)
    assert proc.returncode == 1 and "Traceback" not in proc.stderr + proc.stdout
    lines = proc.stderr.strip().splitlines()
    assert lines and all(line.startswith("ERROR data/shard-") for line in lines)
    assert any("sha256 does not match the manifest" in line for line in lines)
