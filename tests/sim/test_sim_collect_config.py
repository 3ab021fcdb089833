"""CollectConfig: built and checked once, passed whole to collect, rebuilt from a stored run."""

from __future__ import annotations

import json

import numpy as np
import pytest
from sim_helpers import collect_interrupted

import locodata
from locodata.cli import main
from locodata.collect.collection import collect
from locodata.collect.config import CollectConfig, CollectError
from locodata.dataset.synthetic import make_synthetic_dataset

ARGS = dict(episodes=2, seconds=0.4, seed=5, command_vx="0.6:0.9")


def frames(path):
    ds = locodata.open(path)
    return [ds.episode(i)["action"] for i in range(ds.num_episodes)]


def test_a_config_collects_what_the_keywords_collect(tmp_path):
    config = CollectConfig.build("go1", "flat", **ARGS)
    collect(tmp_path / "a", config, workers=0)
    collect(tmp_path / "b", "go1", "flat", **ARGS, workers=0)
    assert all(np.array_equal(x, y) for x, y in zip(frames(tmp_path / "a"),
                                                    frames(tmp_path / "b"), strict=True))
    with pytest.raises(CollectError, match="terrains in the CollectConfig"):
        collect(tmp_path / "c", config, "flat")


def test_resumed_from_rebuilds_the_stored_run(tmp_path, capsys):
    config = CollectConfig.build("go1,b2", "flat", **ARGS)
    out = tmp_path / "pool"

    collect_interrupted(out, config)
    assert CollectConfig.resumed_from(out) == config
    # the command line resumes it with no robots, terrains or options
    assert main(["collect", "--out", str(out), "--resume", "--workers", "0"]) == 0
    full = tmp_path / "full"
    collect(full, config, workers=0)
    assert all(np.array_equal(x, y) for x, y in zip(frames(out), frames(full), strict=True))
    assert len(frames(out)) == 4
    with pytest.raises(CollectError, match="not a dataset written by locodata collect"):
        CollectConfig.resumed_from(make_synthetic_dataset(
            tmp_path / "syn", robots=["go1"], terrains=["flat"], episodes_per_group=1,
            length=5).root)


def test_expert_options_reach_the_expert_and_are_recorded(tmp_path, capsys):
    options = {"stair_gait": {"clearance": 0.15}}
    config = CollectConfig.build("aliengo", "stairs:0.13", episodes=1, seconds=0.4,
                                 expert="trot", expert_options=options)
    assert config.options == options
    collect(tmp_path / "pool", config, workers=0)
    ds = locodata.open(tmp_path / "pool")
    extra = json.loads(ds.episodes["extra"][0].as_py())
    assert extra["expert_params"]["stair_gait"]["clearance"] == 0.15
    assert CollectConfig.resumed_from(tmp_path / "pool") == config
    with pytest.raises(CollectError, match=r"expert 'trot' on aliengo × stairs:0.13: bad expert"
                                           r" options"):
        CollectConfig.build("aliengo", "stairs:0.13", episodes=1, expert="trot",
                            expert_options={"stair_gait": {"clearence": 0.15}})
    assert main(["collect", "--robots", "aliengo", "--terrains", "stairs:0.13", "--episodes",
                 "1", "--seconds", "0.4", "--expert", "trot", "--out", str(tmp_path / "cli"),
                 "--workers", "0", "--expert-options", '{"stair_gait": {"clearance": 0.12}}',
                 "--json"]) == 0
    extra = json.loads(locodata.open(tmp_path / "cli").episodes["extra"][0].as_py())
    assert extra["expert_params"]["stair_gait"]["clearance"] == 0.12
    assert main(["collect", "--robots", "go1", "--terrains", "flat", "--out",
                 str(tmp_path / "bad"), "--expert-options", "{oops"]) == 1
    assert "--expert-options is not JSON" in capsys.readouterr().err
