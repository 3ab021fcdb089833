"""EvalConfig: one validated configuration per evaluation, rebuilt from an evaluation's results."""

from __future__ import annotations

import pytest

from locodata.eval.config import EvalConfig, EvalError
from locodata.eval.evaluate import evaluate


def test_build_resolves_robots_and_terrains_once_and_refuses_bad_options():
    cfg = EvalConfig.build("expert", "go1,b2,go1", "flat,stairs:0.13,flat", episodes=2)
    assert [r.id for r in cfg.robots] == ["go1", "b2"]
    assert cfg.terrains == ("flat", "stairs:0.13") and cfg.is_expert
    with pytest.raises(EvalError, match="unknown evaluation option"):
        EvalConfig.build("expert", "go1", "flat", episode=2)
    with pytest.raises(EvalError, match="command_vx must be a number"):
        EvalConfig.build("expert", "go1", "flat", command_vx="0.5:1.0")
    with pytest.raises(EvalError, match="unknown backend"):
        EvalConfig.build("expert", "go1", "flat", backend="tensorrt")


def test_an_evaluation_reruns_from_its_results(tmp_path):
    cfg = EvalConfig.build("expert", "go1", "flat", episodes=2, seconds=1.0, seed=3, batch=2)
    first = evaluate(cfg)
    first.save(tmp_path / "eval")
    again = EvalConfig.resumed_from(tmp_path / "eval")
    assert again == cfg
    second = evaluate(again)
    assert [(e.robot, e.terrain, e.episode, e.seed, e.termination, e.mean_velocity)
            for e in second.episodes] == [(e.robot, e.terrain, e.episode, e.seed,
                                          e.termination, e.mean_velocity) for e in first.episodes]
    assert EvalConfig.resumed_from(tmp_path / "eval", seed=4).seed == 4
    with pytest.raises(EvalError, match="not the results of a locodata evaluation"):
        EvalConfig.resumed_from(tmp_path)
