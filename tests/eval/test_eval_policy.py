"""Evaluation of a trained run: roles from the composed manifest, data commands, attention."""

from __future__ import annotations

import numpy as np
import pytest
import torch  # the bc extra (in dev) must be installed
from tests_eval_helpers import TINY_WINDOW

from locodata.eval.evaluate import commands_by_skill, evaluate, roles_of


@pytest.fixture(scope="module")
def policy_results(tiny_run, setting4):
    return evaluate(tiny_run, robots="go1,stoch3,b1", terrains="flat,stairs:0.17",
                    episodes=1, seconds=0.6, setting_from=setting4.root, batch=4,
                    attention="flat")


def test_roles_from_the_composed_manifest(policy_results):
    res = policy_results
    assert res.config["setting"] == "4"
    assert [res.cell(r, "flat").role for r in ("go1", "stoch3", "b1")] == ["SO", "FO", "ZS"]
    assert [res.role(r) for r in ("go1", "stoch3", "b1")] == ["SO", "FO", "ZS"]
    md = res.to_markdown(title=res.config["title"])
    assert "setting 4" in md and "| b1 | ZS |" in md and "| stoch3 | FO |" in md


def test_the_policy_runs_closed_loop(policy_results):
    res = policy_results
    assert len(res.episodes) == 6
    for e in res.episodes:
        assert 1 <= e.steps <= 30
        assert e.termination in ("time_limit", "fall", "nonfinite_action")


def test_attention_weights_recorded_for_the_chosen_terrain(policy_results):
    res = policy_results
    for r in ("go1", "stoch3", "b1"):
        w = res.traces[(r, "flat")].attention
        assert set(w) == {"obs", "gru"}
        for block in ("obs", "gru"):
            assert w[block].shape == (4, TINY_WINDOW)
            np.testing.assert_allclose(w[block].sum(-1), 1.0, atol=1e-5)
        assert not res.traces[(r, "stairs:0.17")].attention
    assert res.config["attention_terrains"] == ["flat"]


def test_command_from_data_uses_the_skill_medians(tiny_run, setting4):
    by_skill = commands_by_skill(setting4)
    res = evaluate(tiny_run, robots="b1", terrains="flat,stairs:0.13,slope:25", episodes=1,
                   seconds=0.2, setting_from=setting4.root, command_from_data=True,
                   attention="none")
    assert res.cell("b1", "flat").command[0] == pytest.approx(by_skill["flat"]["command_vx"])
    stair = res.cell("b1", "stairs:0.13")
    assert stair.command[0] == pytest.approx(by_skill["stair"]["command_vx"])
    assert "stair episodes" in stair.command_source
    slope = res.cell("b1", "slope:25")
    assert "no slope data" in slope.command_source
    assert slope.command[0] == pytest.approx(by_skill["flat"]["command_vx"])
    assert "data: median" in res.to_markdown()


def test_roles_default_to_the_runs_training_data(tiny_run):
    res = evaluate(tiny_run, robots="go1,a1", terrains="flat", episodes=1, seconds=0.1,
                   attention="none")
    assert res.cell("go1", "flat").role == "SO" and res.cell("a1", "flat").role == "ZS"


def test_roles_derived_without_a_manifest_table(eval_pool):
    roles = roles_of(eval_pool)
    assert roles == {"go1": "FS", "stoch3": "FS", "b2": "FS"}


def test_in_process_evaluation_leaves_torch_threads_as_they_were(tiny_run):
    before = torch.get_num_threads()
    torch.set_num_threads(2)
    try:
        evaluate(tiny_run, robots="go1", terrains="flat", episodes=1, seconds=0.1,
                 attention="none", workers=0)
        assert torch.get_num_threads() == 2
    finally:
        torch.set_num_threads(before)


def test_exported_backends_run_the_same_episodes(tiny_run, tmp_path, monkeypatch):
    """``backend="numba"`` / ``"onnx"`` evaluate the deployed artefacts: the same closed loop
    as torch (1e-5 apart per step), refused before any episode when the export is missing."""
    import shutil

    from locodata.bc import export_native, export_onnx
    from locodata.eval.config import EvalError

    run = tmp_path / "run"
    shutil.copytree(tiny_run, run)
    with pytest.raises(EvalError, match="locodata export .* --native"):
        evaluate(run, robots="go1", terrains="flat", episodes=1, seconds=0.4,
                 attention="none", backend="numba")
    with pytest.raises(EvalError, match="unknown backend"):
        evaluate(run, robots="go1", terrains="flat", episodes=1, seconds=0.4,
                 attention="none", backend="jax")
    export_native(run)
    export_onnx(run)
    from locodata.bc.deploy.policy import Policy

    loaded, load = [], Policy.load.__func__
    monkeypatch.setattr(Policy, "load", classmethod(
        lambda cls, *a, **k: loaded.append(k.get("backend")) or load(cls, *a, **k)))
    got = {b: evaluate(run, robots="go1,b1", terrains="flat", episodes=2, seconds=0.4,
                       attention="none", backend=b) for b in ("torch", "numba", "onnx")}
    assert got["numba"].config["backend"] == "numba"
    assert set(loaded) == {"torch", "numba", "onnx"}  # the episodes ran on each backend
    for b in ("numba", "onnx"):
        for want, have in zip(got["torch"].episodes, got[b].episodes, strict=True):
            assert (have.robot, have.steps, have.termination) == (
                want.robot, want.steps, want.termination)
            assert have.mean_velocity == pytest.approx(want.mean_velocity, abs=1e-4)
            assert have.max_base_x == pytest.approx(want.max_base_x, abs=1e-4)


def test_a_run_whose_dataset_changed_is_not_evaluated_with_its_new_commands(tmp_path):
    import torch
    from tests_eval_helpers import TINY_MODEL, TINY_WINDOW

    from locodata.bc import TrainConfig, train
    from locodata.dataset.synthetic import make_synthetic_dataset
    from locodata.eval.config import EvalError

    torch.set_num_threads(1)
    data = tmp_path / "pool"
    make_synthetic_dataset(data, robots=["go1"], terrains=["flat"], episodes_per_group=4,
                           length=(20, 40), seed=1)
    run = tmp_path / "run"
    train(TrainConfig(data=str(data), out=str(run), steps=2, batch=4, warmup=1,
                      window=TINY_WINDOW, model=TINY_MODEL, save_every=2, log_every=1))
    args = dict(robots="go1", terrains="flat", episodes=1, seconds=0.1, attention="none",
                workers=0, command_from_data=True)
    evaluate(run, **args)  # the data as it was trained on
    make_synthetic_dataset(data, robots=["go1"], terrains=["flat"], episodes_per_group=2,
                           length=(20, 40), seed=2, mode="append")  # e.g. a DAgger round
    with pytest.raises(EvalError, match="changed since the run was trained"):
        evaluate(run, **args)
    assert evaluate(run, **args, setting_from=data).cell("go1", "flat").episodes
