"""Bad input gives one clear error before anything runs; the CLI prints it in one line."""

from __future__ import annotations

import json
import shutil

import pytest

from locodata.cli import main
from locodata.errors import LocoDataError, RobotError, TerrainError
from locodata.eval.config import EvalError
from locodata.eval.evaluate import evaluate


def _copy_run(run, tmp_path, edit):
    dst = tmp_path / "run-copy"
    shutil.copytree(run, dst)
    cfg = json.loads((dst / "config.json").read_text())
    edit(cfg)
    (dst / "config.json").write_text(json.dumps(cfg))
    return dst


def test_a_run_from_a_different_layout(tiny_run, tmp_path):
    def add_term(cfg):
        cfg["layout"]["name"] = "with-foot-force"
        cfg["layout"]["terms"].append({"feature": "foot_force_xyz", "lag": 0,
                                       "relative_to_default": False})

    run = _copy_run(tiny_run, tmp_path, add_term)
    with pytest.raises(EvalError, match="layout 'with-foot-force' reads 'foot_force_xyz'"):
        evaluate(run, robots="go1", terrains="flat")


def test_a_run_with_another_action_size(tiny_run, tmp_path):
    def shrink(cfg):
        cfg["model"]["action_dim"] = 8

    run = _copy_run(tiny_run, tmp_path, shrink)
    with pytest.raises(EvalError, match="outputs 8 actions; LocoEnv takes 12"):
        evaluate(run, robots="go1", terrains="flat")


def test_not_a_run(eval_pool, tmp_path):
    with pytest.raises(EvalError, match="not a locodata training run .* dataset, not a run"):
        evaluate(eval_pool.root, robots="go1", terrains="flat")
    with pytest.raises(EvalError, match="no such training run folder"):
        evaluate(tmp_path / "missing", robots="go1", terrains="flat")


@pytest.mark.parametrize(("kwargs", "error", "match"), [
    ({"robots": "go1,robodog"}, RobotError, "unknown robot 'robodog'"),
    ({"terrains": "flat,stairs:abc"}, TerrainError, "step height 'abc' is not a number"),
    ({"terrains": "mud"}, TerrainError, "bad terrain 'mud'"),
    ({"terrains": "stairs:0.45"}, TerrainError, "impossible for robot 'go1'"),
    ({"episodes": 0}, EvalError, "episodes must be at least 1"),
    ({"seconds": -1.0}, EvalError, "seconds must be positive"),
    ({"command_from_data": True}, EvalError, "--command-from-data needs --setting-from"),
    ({"expert": "moonwalk"}, LocoDataError, "unknown expert 'moonwalk'"),
])
def test_bad_arguments(kwargs, error, match):
    args = {"robots": "go1", "terrains": "flat", **kwargs}
    with pytest.raises(error, match=match):
        evaluate("expert", **args)


def test_setting_from_must_be_a_dataset(tmp_path):
    with pytest.raises(EvalError, match="--setting-from"):
        evaluate("expert", robots="go1", terrains="flat", setting_from=tmp_path)


def test_cli_prints_one_line_and_exits_1(eval_pool, tmp_path, capsys):
    code = main(["eval", "--policy", str(eval_pool.root), "--robots", "go1", "--terrains",
                 "flat", "--out", str(tmp_path / "o")])
    err = capsys.readouterr().err.strip()
    assert code == 1 and err.startswith("error: ") and "\n" not in err
    assert "not a locodata training run" in err
    assert not (tmp_path / "o").exists()
    code = main(["eval", "--policy", "expert", "--robots", "nope", "--terrains", "flat",
                 "--out", str(tmp_path / "o")])
    assert code == 1 and "unknown robot 'nope'" in capsys.readouterr().err


def test_unknown_roles_are_explained_in_the_table(tiny_run, tmp_path):
    def lose_data(cfg):
        cfg["dataset"]["uri"] = str(tmp_path / "gone")

    run = _copy_run(tiny_run, tmp_path, lose_data)
    res = evaluate(run, robots="go1", terrains="flat", seconds=0.1, attention="none")
    assert res.role("go1") in ("", None)
    assert f"Note: the run's dataset ({tmp_path / 'gone'}) cannot be opened: roles unknown." \
        in res.to_markdown()


def test_empty_selections_and_a_misspelt_attention_terrain():
    with pytest.raises(EvalError, match="no robots to evaluate"):
        evaluate("expert", robots=[], terrains="flat")
    with pytest.raises(EvalError, match="no terrains to evaluate"):
        evaluate("expert", robots="go1", terrains=[])


def test_attention_on_a_terrain_not_evaluated(tiny_run):
    with pytest.raises(EvalError, match=r"--attention names stairs:0.17, which is not among"
                                        r" the evaluated terrains \(flat\)"):
        evaluate(tiny_run, robots="go1", terrains="flat", attention="stairs:0.17")
