"""External ONNX / TorchScript experts behind observation adapters."""

from __future__ import annotations

import numpy as np
import onnx
import onnxruntime  # noqa: F401 - the bc extra (in dev) must be installed
import pytest
import torch

from locodata import robots
from locodata.experts import ExpertError, make_expert
from locodata.experts.policy_file import ADAPTERS, TYPE_MAJOR, PolicyFileExpert
from locodata.sim import LocoEnv


def linear_onnx(path, weight, bias):
    from onnx import TensorProto, helper, numpy_helper

    graph = helper.make_graph(
        [helper.make_node("MatMul", ["obs", "W"], ["h"]), helper.make_node("Add", ["h", "b"],
                                                                             ["actions"])],
        "policy",
        [helper.make_tensor_value_info("obs", TensorProto.FLOAT, [1, weight.shape[0]])],
        [helper.make_tensor_value_info("actions", TensorProto.FLOAT, [1, 12])],
        [numpy_helper.from_array(weight, "W"), numpy_helper.from_array(bias, "b")],
    )
    model = helper.make_model(graph, opset_imports=[helper.make_opsetid("", 13)])
    model.ir_version = 8
    onnx.save(model, str(path))


def test_onnx_policy_with_legged_gym_adapter(tmp_path):
    rng = np.random.default_rng(0)
    weight = (0.01 * rng.standard_normal((48, 12))).astype(np.float32)
    bias = (0.1 * rng.standard_normal(12)).astype(np.float32)
    path = tmp_path / "policy.onnx"
    linear_onnx(path, weight, bias)
    env = LocoEnv("go1", "flat", episode_seconds=0.2)
    expert = make_expert(f"onnx:{path}", env.robot, env.terrain)
    assert expert.name == "onnx:policy.onnx" and ADAPTERS["legged_gym"].dim == 48
    obs, info = env.reset(seed=0)
    expert.reset(env.robot, env.terrain, seed=0)
    for _ in range(3):
        x = expert.policy_input(obs, info["privileged"])
        action = expert.act(obs, info["privileged"])
        assert np.allclose(action, x[0] @ weight + bias, atol=1e-5)  # both action scales 0.25
        obs, _, _, _, info = env.step(action)
    x = expert.policy_input(obs, info["privileged"])
    assert np.allclose(x[0, 36:48], action, atol=1e-5)  # last action term
    q_rel = obs["joint_pos"] - np.asarray(env.robot.default_joint_pos, np.float32)
    assert np.allclose(x[0, 12:24], q_rel, atol=1e-6)
    assert np.allclose(x[0, 0:3], 2.0 * info["privileged"]["base_lin_vel"], atol=1e-6)


def test_onnx_input_width_mismatch_is_clear(tmp_path):
    path = tmp_path / "p45.onnx"
    linear_onnx(path, np.zeros((45, 12), np.float32), np.zeros(12, np.float32))
    with pytest.raises(ExpertError, match="expects 45 inputs, adapter 'legged_gym' gives 48"):
        make_expert(f"onnx:{path}", robots.get("go1"), "flat")


def test_torchscript_policy_with_isaaclab_joint_order(tmp_path):
    torch.manual_seed(0)
    net = torch.nn.Linear(48, 12)
    path = tmp_path / "policy.pt"
    torch.jit.script(net).save(str(path))
    go1 = robots.get("go1")
    expert = PolicyFileExpert(path, go1, "flat", adapter="isaaclab")
    env = LocoEnv(go1, "flat", episode_seconds=0.2)
    obs, info = env.reset(seed=1)
    x = expert.policy_input(obs, info["privileged"])
    q_rel = obs["joint_pos"] - np.asarray(go1.default_joint_pos, np.float32)
    assert np.allclose(x[0, 12:24], q_rel[TYPE_MAJOR], atol=1e-6)  # type-major order
    action = expert.act(obs, info["privileged"])
    with torch.no_grad():
        raw = net(torch.from_numpy(x)).numpy()[0]
    canonical = np.empty(12)
    canonical[TYPE_MAJOR] = raw
    assert np.allclose(action, canonical, atol=1e-5)


def test_policy_file_errors(tmp_path):
    go1 = robots.get("go1")
    with pytest.raises(ExpertError, match="policy file not found"):
        make_expert(f"onnx:{tmp_path}/missing.onnx", go1, "flat")
    junk = tmp_path / "junk.onnx"
    junk.write_bytes(b"not a model")
    with pytest.raises(ExpertError, match="not a loadable ONNX policy"):
        make_expert(f"onnx:{junk}", go1, "flat")
    with pytest.raises(ExpertError, match="unknown adapter"):
        PolicyFileExpert(junk, go1, "flat", adapter="nope")
