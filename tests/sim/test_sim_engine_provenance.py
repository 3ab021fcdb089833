"""The physics engine is part of the data: recorded by collect, checked by resume, compose,
replay and the reproduction's caches."""

from __future__ import annotations

import json
from pathlib import Path

import mujoco
import pytest

import locodata
from locodata.collect.collection import collect
from locodata.collect.config import ResumeMismatchError
from locodata.errors import SelectionError
from locodata.sim.robot_model import DECIMATION, SIM_DT, simulator_record

ARGS = dict(robots="go1", terrains="flat", episodes=1, seconds=0.3)


def collected_under(monkeypatch, out, version=None, **kw):
    """Collect with mujoco reporting ``version`` (the installed release when None)."""
    with monkeypatch.context() as m:
        if version is not None:
            m.setattr(mujoco, "__version__", version)
        collect(out, **{**ARGS, **kw}, workers=0)
    return out


def test_collect_records_the_engine_in_the_manifest(tmp_path, capsys):
    out = collect(tmp_path / "pool", **ARGS, workers=0).out
    sim = locodata.open(out).manifest.provenance.simulator
    assert (sim.name, sim.version) == ("mujoco", mujoco.__version__)
    assert (sim.dt, sim.decimation, sim.integrator) == (SIM_DT, DECIMATION, "implicitfast")
    assert sim.control_dt * locodata.open(out).manifest.fps == pytest.approx(1.0)
    doc = json.loads((tmp_path / "pool" / "locodata.json").read_text())
    assert doc["provenance"]["simulator"]["version"] == mujoco.__version__
    assert not [p for p in locodata.validate(out) if p.severity == "error"]
    from locodata.cli import main

    assert main(["info", str(out)]) == 0
    assert f"simulated with mujoco {mujoco.__version__}" in capsys.readouterr().out


def test_resume_refuses_a_pool_of_another_engine_release(tmp_path, monkeypatch):
    out = collected_under(monkeypatch, tmp_path / "old", "4.1.0")
    with pytest.raises(ResumeMismatchError, match=r"\(simulator\).*stored under mujoco 4\.1\.0"):
        collect(out, **ARGS, workers=0, resume=True)
    with monkeypatch.context() as m:  # the same release resumes (here: nothing left to do)
        m.setattr(mujoco, "__version__", "4.1.0")
        assert collect(out, **ARGS, workers=0, resume=True).skipped == 1


def test_reproduce_does_not_reuse_a_pool_recorded_under_another_engine(tmp_path, monkeypatch):
    from locodata.paper.pipeline import ExperimentError, Reporter, collect_pools, scale_named

    scale = scale_named("demo", flat_episodes=1, flat_seconds=0.2)
    cells = {"flat": ["go1"], "stair": []}
    with monkeypatch.context() as m:
        m.setattr(mujoco, "__version__", "4.1.0")
        collect_pools(tmp_path, cells, scale, workers=0, seed=0, reporter=Reporter())
    with pytest.raises(ExperimentError, match=r"pool-flat: holds a pool collected with other"
                                              r" settings \(simulator\)"):
        collect_pools(tmp_path, cells, scale, workers=0, seed=0, reporter=Reporter())


def test_reproduce_keys_its_evaluations_on_the_engine(monkeypatch):
    from locodata.paper import pipeline

    class Stop(Exception):
        pass

    def stop(*args):
        raise Stop

    seen = []
    monkeypatch.setattr(pipeline, "stage_key", lambda **inputs: seen.append(inputs) or "k")
    monkeypatch.setattr(pipeline, "check_stage", stop)
    monkeypatch.setattr(pipeline, "sha256_file", lambda path: "w")
    monkeypatch.setattr(pipeline, "data_fingerprint", lambda path: {})
    scale = pipeline.scale_named("demo")
    for version in ("4.1.0", "4.2.0"):
        monkeypatch.setattr(mujoco, "__version__", version)
        with pytest.raises(Stop):
            pipeline.eval_setting("1", Path("run"), Path("data"), Path("root"), scale,
                                  workers=0, seed=0, reporter=pipeline.Reporter())
    assert [k["simulator"]["version"] for k in seen] == ["4.1.0", "4.2.0"]


def test_compose_carries_the_engine_and_refuses_two(tmp_path, monkeypatch):
    flat = collect(tmp_path / "flat", **ARGS, workers=0).out
    ds = locodata.compose({"name": "one", "flat": ["go1"], "stair": []}, [flat],
                          tmp_path / "composed", include_failed=True)
    assert ds.manifest.provenance.simulator == simulator_record()
    other = collected_under(monkeypatch, tmp_path / "other", "4.1.0", robots="b2")
    with pytest.raises(SelectionError, match=r"different physics engines: mujoco"):
        locodata.compose({"name": "two", "flat": ["go1", "b2"], "stair": []}, [flat, other],
                         tmp_path / "mixed", include_failed=True)


def test_replay_warns_when_the_installed_engine_differs(tmp_path, monkeypatch):
    from locodata.sim.replay import check_replay

    out = collect(tmp_path / "pool", **ARGS, workers=0).out
    assert check_replay(out, episodes=1) == []
    monkeypatch.setattr(mujoco, "__version__", "9.9.9")
    problems = check_replay(out, episodes=1)
    assert [p.severity for p in problems] == ["warning"]
    assert f"version {simulator_record().version}" not in problems[0].message
    assert "another physics engine: version " in problems[0].message
    assert "(installed: 9.9.9)" in problems[0].message
