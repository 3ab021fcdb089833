"""`locodata collect` DART noise and resume: each expert's default per robot and terrain, explicit
override, and the stored fingerprints of older releases."""

from __future__ import annotations

import json

import numpy as np
import pytest

import locodata
from locodata.cli import main
from locodata.collect.collection import collect
from locodata.collect.config import CollectConfig

MIXED = dict(robots="go1", terrains="flat,stairs:0.13", episodes=1, seconds=0.5)


def rows_and_episodes(path):
    ds = locodata.open(path)
    return ds, ds.episodes.to_pylist(), [ds.episode(i) for i in range(ds.num_episodes)]


def stored_as_before(out, monkeypatch, stored, **args):
    """Collect the first of two episodes into ``out`` as an older release would have.

    ``stored(params)`` turns today's fingerprint into the one that release stored; the run is
    interrupted after one episode, so a resume has one task left.
    """
    today = CollectConfig.fingerprint

    def old_fingerprint(self):
        return stored(today(self))

    def stop_after_one(summary, result):
        raise KeyboardInterrupt

    with monkeypatch.context() as patch:
        patch.setattr(CollectConfig, "fingerprint", old_fingerprint)
        with pytest.raises(KeyboardInterrupt):
            collect(out, **args, progress=stop_after_one)


def without(*keys):
    """A fingerprint rewrite that drops ``keys`` (fields older releases did not store)."""
    return lambda params: {k: v for k, v in params.items() if k not in keys}


@pytest.fixture(scope="module")
def mixed(tmp_path_factory):
    out = tmp_path_factory.mktemp("noise") / "mixed"
    collect(out, **MIXED, seed=5)
    return out


def test_default_noise_is_each_terrains_expert_default(mixed):
    ds, rows, eps = rows_and_episodes(mixed)
    # Go1 on 13 cm stairs: the trot's stairs mode, whose default σ is the crawl's
    assert [(r["terrain"], r["expert"]) for r in rows] == [("flat", "trot"),
                                                           ("stairs:0.13", "trot")]
    sigmas = [json.loads(r["perturbation"])["action_noise_std"] for r in rows]
    assert sigmas == [0.2, 0.05]
    measured = [float(np.std(e["action_applied"] - e["action"])) for e in eps]
    assert 0.15 < measured[0] < 0.25 and 0.035 < measured[1] < 0.065
    stored = ds.manifest.extra["collect"]
    assert stored["noise"] is None
    assert stored["noise_by_terrain"] == {"flat": 0.2, "stairs:0.13": 0.05}


def test_robots_on_one_terrain_keep_their_own_experts_default_noise(tmp_path):
    """`auto` on 17 cm stairs: the crawl for Go1 (σ 0.02), the trot's stairs mode for B2 (0.05)."""
    config = CollectConfig.build("go1,b2", "stairs:0.17", episodes=1, seconds=0.5)
    assert config.noise_by_terrain() == {"stairs:0.17": {"go1": 0.02, "b2": 0.05}}
    with pytest.raises(locodata.LocoDataError, match="different default noise per robot"):
        config.noise_for("stairs:0.17")
    out = tmp_path / "mixed-robots"
    collect(out, "go1,b2", "stairs:0.17", episodes=1, seconds=0.5)
    ds, rows, eps = rows_and_episodes(out)
    assert [(r["robot_id"], r["expert"]) for r in rows] == [("go1", "stairs"), ("b2", "trot")]
    assert [json.loads(r["perturbation"])["action_noise_std"] for r in rows] == [0.02, 0.05]
    assert ds.manifest.extra["collect"]["noise_by_terrain"] == {
        "stairs:0.17": {"go1": 0.02, "b2": 0.05}}
    summary = collect(out, "go1,b2", "stairs:0.17", episodes=1, seconds=0.5, resume=True)
    assert summary.skipped == 2 and summary.episodes == 0


def test_explicit_noise_applies_to_every_task(tmp_path):
    out = tmp_path / "explicit"
    assert main(["collect", "--robots", "go1", "--terrains", "flat,stairs:0.13",
                 "--episodes", "1", "--seconds", "0.5", "--noise", "0.1", "--out", str(out),
                 "--json"]) == 0
    ds, rows, eps = rows_and_episodes(out)
    assert [json.loads(r["perturbation"])["action_noise_std"] for r in rows] == [0.1, 0.1]
    assert all(0.07 < np.std(e["action_applied"] - e["action"]) < 0.13 for e in eps)
    assert ds.manifest.extra["collect"]["noise_by_terrain"] == {"flat": 0.1,
                                                                "stairs:0.13": 0.1}


def test_config_resolves_forced_and_policy_experts(tmp_path):
    import torch

    assert CollectConfig.build("go1", "stairs:0.13", episodes=1, seconds=1.0,
                       expert="stairs").noise_by_terrain() == {"stairs:0.13": 0.02}
    assert CollectConfig.build("go1", "flat,slope:10", episodes=1, seconds=1.0,
                       expert="stairs").noise_by_terrain() == {"flat": 0.02, "slope:10": 0.02}
    path = tmp_path / "zero.pt"
    torch.jit.script(torch.nn.Linear(48, 12)).save(str(path))
    config = CollectConfig.build("go1", "stairs:0.13", episodes=1, seconds=1.0,
                         expert=f"torchscript:{path}")
    assert config.noise_by_terrain() == {"stairs:0.13": 0.2}
    assert config.noise_for("stairs:0.13") == config.noise_for("stairs:0.13", "go1") == 0.2
    with pytest.raises(locodata.LocoDataError, match="noise must be >= 0"):
        CollectConfig.build("go1", "flat", episodes=1, seconds=1.0, noise=-0.1)


def test_resume_resolves_the_same_way_and_matches_an_uninterrupted_run(mixed, tmp_path):
    partial = tmp_path / "partial"

    def stop_after_one(summary, result):
        if summary.episodes == 1:
            raise KeyboardInterrupt

    with pytest.raises(KeyboardInterrupt):
        collect(partial, **MIXED, seed=5, progress=stop_after_one)
    assert locodata.open(partial).num_episodes == 1
    with pytest.raises(locodata.LocoDataError, match=r"different parameters \(noise,"):
        collect(partial, **MIXED, seed=5, resume=True, noise=0.05)
    summary = collect(partial, **MIXED, seed=5, resume=True)
    assert summary.skipped == 1 and summary.episodes == 1
    _, rows_a, eps_a = rows_and_episodes(mixed)
    _, rows_b, eps_b = rows_and_episodes(partial)
    assert [r["perturbation"] for r in rows_a] == [r["perturbation"] for r in rows_b]
    for ea, eb in zip(eps_a, eps_b, strict=True):
        for k in ea:
            assert np.array_equal(ea[k], eb[k]), k


def test_a_run_stored_before_noise_defaults_resumes_with_its_explicit_noise(tmp_path,
                                                                            monkeypatch):
    """Old manifests store one numeric noise and no noise_by_terrain."""
    out = tmp_path / "old"
    args = dict(robots="go1", terrains="flat", episodes=2, seconds=0.5, seed=1)
    stored_as_before(out, monkeypatch, without("noise_by_terrain"), **args, noise=0.2)
    assert "noise_by_terrain" not in locodata.open(out).manifest.extra["collect"]
    with pytest.raises(locodata.LocoDataError, match=r"stored run used --noise 0.2"):
        collect(out, **args, resume=True)
    summary = collect(out, **args, resume=True, noise=0.2)
    assert summary.skipped == 1 and summary.episodes == 1
    rows = locodata.open(out).episodes.to_pylist()
    assert [json.loads(r["perturbation"])["action_noise_std"] for r in rows] == [0.2, 0.2]


def test_a_run_stored_before_auto_chose_per_robot_does_not_resume_onto_another_expert(
        tmp_path, monkeypatch):
    """Old manifests have no ``experts``: their ``auto`` ran the crawl on every stair cell."""
    runs = {}
    for robot in ("b2", "go1"):
        out = tmp_path / robot
        args = dict(robots=robot, terrains="stairs:0.17", episodes=2, seconds=0.5, seed=1)
        stored_as_before(out, monkeypatch, without("experts"), **args)
        assert "experts" not in locodata.open(out).manifest.extra["collect"]
        runs[robot] = (out, args)
    out, args = runs["b2"]  # auto now runs the trot for B2 on 17 cm stairs
    with pytest.raises(locodata.LocoDataError, match=r"experts.*trot's stairs mode"):
        collect(out, **args, resume=True)
    out, args = runs["go1"]  # Go1 keeps the crawl: the old run resumes
    summary = collect(out, **args, resume=True)
    assert summary.skipped == 1 and summary.episodes == 1
    assert locodata.open(out).episodes["expert"].to_pylist() == ["stairs", "stairs"]
    fresh = CollectConfig.build("b2,go1", "stairs:0.13,stairs:0.17", episodes=1, seconds=1.0)
    assert fresh.fingerprint()["expert_modes"] == {
        "b2": {"stairs:0.13": "stairs", "stairs:0.17": "stairs"},
        "go1": {"stairs:0.13": "stairs", "stairs:0.17": ""}}
    assert fresh.fingerprint()["experts"] == {
        "b2": {"stairs:0.13": "trot", "stairs:0.17": "trot"},
        "go1": {"stairs:0.13": "trot", "stairs:0.17": "stairs"}}


def test_a_ramp_run_stored_before_modes_were_recorded_does_not_resume_in_another_mode(
        tmp_path, monkeypatch):
    """Old manifests have no ``expert_modes``: their trot ran the stairs mode on stairs only."""
    runs = {}
    for terrain in ("slope:15", "slope:5"):
        out = tmp_path / terrain.replace(":", "_")
        args = dict(robots="b2", terrains=terrain, episodes=2, seconds=0.5, seed=1)
        stored_as_before(out, monkeypatch, without("expert_modes"), **args)
        runs[terrain] = (out, args)
    out, args = runs["slope:15"]  # the trot now runs its stairs mode on this ramp
    with pytest.raises(locodata.LocoDataError, match=r"expert_modes.*ramps of 10° or more"):
        collect(out, **args, resume=True)
    out, args = runs["slope:5"]  # a gentle ramp keeps the flat trot: the old run resumes
    summary = collect(out, **args, resume=True)
    assert summary.skipped == 1 and summary.episodes == 1


def test_a_crawl_run_stored_with_the_old_default_noise_is_refused_with_a_hint(tmp_path,
                                                                          monkeypatch):
    """Before the crawl's default σ became 0.02 a default-noise stair run stored 0.05."""
    out = tmp_path / "crawl"
    args = dict(robots="go1", terrains="stairs:0.17", episodes=2, seconds=0.5, seed=1)
    stored_as_before(out, monkeypatch,
                     lambda params: {**params, "noise_by_terrain": {"stairs:0.17": 0.05}},
                     **args)
    with pytest.raises(locodata.LocoDataError, match=r"noise_by_terrain.*crawl's is now 0.02"):
        collect(out, **args, resume=True)


def test_the_crawl_records_the_speed_it_walks_at_and_old_crawl_runs_do_not_resume(
        tmp_path, monkeypatch):
    """The crawl ignores the command: collect gives (and records) its 0.05 m/s, not 1 m/s."""
    config = CollectConfig.build("go1,b2", "stairs:0.17", episodes=1, seconds=0.5, command_vx=1.0)
    assert config.fingerprint()["commands"] == {"go1": {"stairs:0.17": [0.05, 0.05]},
                                                "b2": {"stairs:0.17": [0.5, 0.5]}}
    runs = {}
    for robot in ("go1", "b2"):
        out = tmp_path / robot
        args = dict(robots=robot, terrains="stairs:0.17", episodes=2, seconds=0.5, seed=1)
        stored_as_before(out, monkeypatch, without("commands"), **args)
        runs[robot] = (out, args)
    out, args = runs["go1"]
    ds = locodata.open(out)
    assert np.allclose(ds.episodes["command"].to_pylist(), [[0.05, 0.0, 0.0]])
    assert np.allclose(ds.episode(0)["command"][:, 0], 0.05)  # what the observations held
    # stored without per-cell commands: its crawl episodes recorded the 1 m/s asked for
    with pytest.raises(locodata.LocoDataError, match=r"commands.*crawl now gets"):
        collect(out, **args, resume=True)
    out, args = runs["b2"]  # the trot's stairs mode clamped before too: the old run resumes
    assert collect(out, **args, resume=True).skipped == 1


def test_a_run_whose_episodes_ran_other_expert_params_does_not_resume(tmp_path, monkeypatch):
    """The fingerprint holds each cell's expert parameters; runs stored before it did are
    compared with what their episodes recorded (a session-8 crawl had no episode search)."""
    from locodata.experts.crawl.expert import StairsExpert

    args = dict(robots="go1", terrains="stairs:0.17", episodes=2, seconds=0.5, seed=1)
    config = CollectConfig.build(**args)
    assert config.fingerprint()["expert_params"]["go1"]["stairs:0.17"]["episode_search"] is True
    same = tmp_path / "same"
    stored_as_before(same, monkeypatch, without("expert_params"), **args)
    assert "expert_params" not in locodata.open(same).manifest.extra["collect"]
    assert collect(same, **args, resume=True).skipped == 1
    older = tmp_path / "older"
    describe = StairsExpert.describe

    def describe_as_before(self):
        return {k: v for k, v in describe(self).items() if k not in ("episode_search",
                                                                      "step_back")}

    with monkeypatch.context() as patch:
        patch.setattr(StairsExpert, "describe", describe_as_before)
        stored_as_before(older, monkeypatch, without("expert_params"), **args)
    with pytest.raises(locodata.LocoDataError, match=r"expert_params.*episode_search"):
        collect(older, **args, resume=True)
    new = tmp_path / "new"  # a run stored today keeps its parameters in the fingerprint
    stored_as_before(new, monkeypatch, lambda params: params, **args)
    assert locodata.open(new).manifest.extra["collect"]["expert_params"] == \
        config.fingerprint()["expert_params"]
    with monkeypatch.context() as patch:
        patch.setattr(StairsExpert, "describe", describe_as_before)
        with pytest.raises(locodata.LocoDataError, match=r"expert_params"):
            collect(new, **args, resume=True)
