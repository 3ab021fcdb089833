"""ONNX export: a single-step graph with explicit state that agrees with torch."""

from __future__ import annotations

import json

import numpy as np
import pytest

from locodata.bc import Policy, export_onnx, load_model
from locodata.bc.deploy.export import compare_rollout
from locodata.bc.deploy.step import PolicyStep
from locodata.errors import LocoDataError

onnx = pytest.importorskip("onnx")
pytest.importorskip("onnxruntime")

SIGNALS = ("joint_pos", "joint_vel", "projected_gravity", "base_ang_vel", "command")


@pytest.fixture(scope="module")
def onnx_run(trained_run):
    export_onnx(trained_run)
    return trained_run


def test_graph_has_explicit_state_and_metadata(onnx_run):
    graph = onnx.load(str(onnx_run / "policy.onnx"))
    state = ["obs_hist", "gru_hist", "steps"]
    assert [i.name for i in graph.graph.input] == ["obs", *state]
    assert [o.name for o in graph.graph.output] == ["action", *[f"next_{n}" for n in state]]
    meta = {p.key: p.value for p in graph.metadata_props}
    assert json.loads(meta["locodata_layout"])["name"] == "groq57"
    assert len(json.loads(meta["locodata_action_names"])) == 12


def test_torch_and_onnxruntime_agree_over_500_steps(onnx_run):
    model, _, mean, std = load_model(onnx_run)
    assert compare_rollout(PolicyStep(model, mean, std), onnx_run / "policy.onnx", 500) < 1e-5


def test_closed_loop_policies_agree_over_500_steps(onnx_run, syn_ds):
    rng = np.random.default_rng(1)
    ep = syn_ds.episode(int(syn_ds.episode_indices[0]))
    a = Policy.load(onnx_run, backend="torch")
    b = Policy.load(onnx_run, backend="onnx")
    a.reset()
    b.reset()
    worst = 0.0
    for t in range(500):
        obs = {k: ep[k][t % len(ep[k])] + rng.normal(0, 0.05, ep[k].shape[1]).astype(np.float32)
               for k in SIGNALS}
        if t == 300:
            a.reset()
            b.reset()
        worst = max(worst, float(np.abs(a.step(obs) - b.step(obs)).max()))
    assert worst < 1e-5


def test_batched_onnx_envs_with_partial_reset_equal_torch(onnx_run, syn_ds):
    """The pre-bound runner swaps two state buffers each step; a partial reset must hit the
    buffer the next step reads."""
    ep = syn_ds.episode(int(syn_ds.episode_indices[0]))
    a = Policy.load(onnx_run, backend="torch", num_envs=3)
    b = Policy.load(onnx_run, backend="onnx", num_envs=3)
    a.reset()
    b.reset()
    worst = 0.0
    for t in range(120):
        if t in (37, 80):
            a.reset([t % 3])
            b.reset([t % 3])
        obs = {k: np.stack([ep[k][t % len(ep[k])] * (1 + 0.1 * i) for i in range(3)])
               for k in SIGNALS}
        out = b.step(obs)
        assert out.shape == (3, 12)
        worst = max(worst, float(np.abs(a.step(obs) - out).max()))
    assert worst < 1e-5


def test_runner_reads_state_names_and_dtypes_from_the_graph(tmp_path):
    """Any state layout runs (e.g. graphs exported before the state changed): here a float
    counter and an int64 counter, each stepped by the graph, with a partial reset between."""
    from onnx import TensorProto, helper

    from locodata.bc.deploy.export import OnnxRunner

    one_f = helper.make_tensor("one_f", TensorProto.FLOAT, [], [1.0])
    one_i = helper.make_tensor("one_i", TensorProto.INT64, [], [1])
    graph = helper.make_graph(
        [helper.make_node("Add", ["acc", "one_f"], ["next_acc"]),
         helper.make_node("Add", ["steps", "one_i"], ["next_steps"]),
         helper.make_node("Mul", ["obs", "next_acc"], ["action"])],
        "counter",
        [helper.make_tensor_value_info("obs", TensorProto.FLOAT, ["N", 3]),
         helper.make_tensor_value_info("acc", TensorProto.FLOAT, ["N", 3]),
         helper.make_tensor_value_info("steps", TensorProto.INT64, ["N", 1])],
        [helper.make_tensor_value_info("action", TensorProto.FLOAT, ["N", 3]),
         helper.make_tensor_value_info("next_acc", TensorProto.FLOAT, ["N", 3]),
         helper.make_tensor_value_info("next_steps", TensorProto.INT64, ["N", 1])],
        [one_f, one_i])
    path = tmp_path / "counter.onnx"
    onnx.save(helper.make_model(graph, opset_imports=[helper.make_opsetid("", 17)]), str(path))
    runner = OnnxRunner(path, num_envs=2)
    assert runner.state_names == ["acc", "steps"]
    assert runner.state["steps"].dtype == np.int64
    obs = np.ones((2, 3), np.float32)
    for _ in range(3):
        action = runner.step(obs)
    np.testing.assert_array_equal(action, 3.0)
    runner.reset([1])
    np.testing.assert_array_equal(runner.step(obs)[:, 0], [4.0, 1.0])
    np.testing.assert_array_equal(runner.state["steps"][:, 0], [4, 1])


def test_onnx_backend_needs_an_export(trained_run, tmp_path):
    import shutil

    copy = tmp_path / "run"
    shutil.copytree(trained_run, copy, ignore=shutil.ignore_patterns("policy.onnx"))
    with pytest.raises(LocoDataError, match="locodata export"):
        Policy.load(copy, backend="onnx")


def test_policy_refuses_a_stale_export(onnx_run, tmp_path):
    """A graph from another step version, or from weights the run no longer has, would run
    silently wrong; Policy.load must refuse it and name the fix."""
    import shutil

    run = tmp_path / "run"
    shutil.copytree(onnx_run, run)
    Policy.load(run, backend="onnx")  # current: loads
    graph = onnx.load(str(run / "policy.onnx"))
    for prop in graph.metadata_props:
        if prop.key == "locodata_step_format":
            prop.value = "1"
    onnx.save(graph, str(run / "policy.onnx"))
    with pytest.raises(LocoDataError, match=r"step format 1.*locodata export"):
        Policy.load(run, backend="onnx")
    export_onnx(run)
    with open(run / "model.safetensors", "ab") as f:  # the run's weights changed since
        f.write(b" ")
    with pytest.raises(LocoDataError, match="other weights"):
        Policy.load(run, backend="onnx")


def test_an_export_that_fails_its_check_leaves_the_previous_graph(onnx_run, tmp_path,
                                                                   monkeypatch):
    import shutil

    from locodata.bc.deploy import export

    run = tmp_path / "run"
    shutil.copytree(onnx_run, run)
    before = (run / "policy.onnx").read_bytes()
    # a graph that disagrees with torch (as an exporter regression would make it)
    monkeypatch.setattr(export, "compare_rollout", lambda *a, **k: 1.0)
    with pytest.raises(LocoDataError, match="disagrees with torch by 1.00e.00; nothing written"):
        export_onnx(run)
    monkeypatch.setattr(export, "compare_rollout", lambda *a, **k: float("nan"))
    with pytest.raises(LocoDataError, match="disagrees with torch by nan; nothing written"):
        export_onnx(run)
    assert (run / "policy.onnx").read_bytes() == before
    assert not list(run.glob("*.tmp"))
