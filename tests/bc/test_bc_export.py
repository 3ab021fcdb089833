"""ONNX export: a single-step graph with explicit state that agrees with torch."""

from __future__ import annotations

import json

import numpy as np
import pytest
from locodata.bc import Policy, export_onnx, load_model
from locodata.bc.export import compare_rollout
from locodata.bc.step import PolicyStep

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
    state = ["obs_k", "obs_v", "gru_k", "gru_v", "steps", "h"]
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


def test_onnx_backend_needs_an_export(trained_run, tmp_path):
    import shutil

    copy = tmp_path / "run"
    shutil.copytree(trained_run, copy, ignore=shutil.ignore_patterns("policy.onnx"))
    with pytest.raises(LocoDataError, match="locodata export"):
        Policy.load(copy, backend="onnx")
