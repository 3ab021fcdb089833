"""The compiled (numba) step: same actions as torch, its own state, refusal of stale exports."""

from __future__ import annotations

import json
import shutil

import numpy as np
import pytest

from locodata.bc import NativeRunner, Policy, export_native, load_model
from locodata.bc.deploy.native import NATIVE_NAME, compare_rollout, read_native
from locodata.bc.deploy.step import PolicyStep
from locodata.errors import LocoDataError

pytest.importorskip("numba")

SIGNALS = ("joint_pos", "joint_vel", "projected_gravity", "base_ang_vel", "command")


@pytest.fixture(scope="module")
def native_run(trained_run):
    export_native(trained_run)
    return trained_run


def _obs(ep, t, rng, scale=1.0):
    return {k: (ep[k][t % len(ep[k])] * scale
                + rng.normal(0, 0.05, ep[k].shape[1])).astype(np.float32) for k in SIGNALS}


def test_file_holds_weights_and_metadata(native_run):
    f = read_native(native_run / NATIVE_NAME)
    assert f["params"].dtype == np.float32 and f["offs"].dtype == np.int64
    assert f["meta"]["layout"]["name"] == "groq57"
    assert len(f["meta"]["action_names"]) == 12


def test_torch_and_compiled_step_agree_over_500_steps(native_run):
    """500 steps: more than the window, so the ring buffer wraps several times."""
    model, _, mean, std = load_model(native_run)
    assert model.config.window < 500
    assert compare_rollout(PolicyStep(model, mean, std), native_run / NATIVE_NAME, 500) < 1e-5


@pytest.mark.parametrize("sizes, steps", [
    ({}, 250),  # the paper's: 4 heads, window 100, two 256-wide head layers
    ({"emb_dim": 48, "gru_hidden": 16, "heads": 8, "window": 3}, 60),  # wider encoding
    ({"emb_dim": 16, "gru_hidden": 48, "heads": 2, "window": 1}, 60),  # wider GRU
    ({"emb_dim": 16, "gru_hidden": 16, "heads": 1, "mlp_layers": 3, "mlp_hidden": 8}, 60),
], ids=["paper", "emb48-gru16", "emb16-gru48-w1", "mlp3"])
def test_random_models_of_other_sizes_agree(tmp_path, sizes, steps):
    import torch

    from locodata.bc.deploy.native import expected_sizes, step_arrays
    from locodata.bc.training.network import GroqLoco, GroqLocoConfig

    torch.manual_seed(0)
    model = GroqLoco(GroqLocoConfig(obs_dim=57, action_dim=12, **sizes)).eval()
    step = PolicyStep(model, torch.randn(57) * 0.1, torch.rand(57) + 0.5).eval()
    params, offs, dims = step_arrays(model, step)
    assert params.size == sum(expected_sizes(dims))
    path = tmp_path / "p.npz"
    np.savez(path, params=params, offs=offs, dims=dims,
             meta=np.array('{"format": 1}'))
    assert compare_rollout(step, path, steps, num_envs=3) < 1e-5


def test_closed_loop_policies_agree_with_resets(native_run, syn_ds):
    rng = np.random.default_rng(1)
    ep = syn_ds.episode(int(syn_ds.episode_indices[0]))
    a = Policy.load(native_run, backend="torch")
    b = Policy.load(native_run, backend="numba")
    assert b.backend == "numba"
    a.reset()
    b.reset()
    worst = 0.0
    for t in range(400):
        obs = _obs(ep, t, rng)
        if t == 250:
            a.reset()
            b.reset()
        worst = max(worst, float(np.abs(a.step(obs) - b.step(obs)).max()))
    assert worst < 1e-5


def test_batched_envs_with_partial_reset_equal_torch(native_run, syn_ds):
    ep = syn_ds.episode(int(syn_ds.episode_indices[0]))
    rng = np.random.default_rng(2)
    a = Policy.load(native_run, backend="torch", num_envs=3)
    b = Policy.load(native_run, backend="numba", num_envs=3)
    a.reset()
    b.reset()
    worst = 0.0
    for t in range(160):
        if t in (37, 80, 81):
            a.reset([t % 3])
            b.reset(np.arange(3) == t % 3)
        obs = {k: np.stack([v * (1 + 0.1 * i) for i in range(3)])
               for k, v in _obs(ep, t, rng).items()}
        out = b.step(obs)
        assert out.shape == (3, 12)
        worst = max(worst, float(np.abs(a.step(obs) - out).max()))
    assert worst < 1e-5


def test_runner_state_is_a_ring_with_a_step_count(native_run):
    runner = NativeRunner(native_run / NATIVE_NAME, num_envs=2)
    W = runner.obs_hist.shape[1]
    obs = np.zeros((2, runner.obs_dim), np.float32)
    for _ in range(W + 3):
        runner.step(obs)
    np.testing.assert_array_equal(runner.count, [W + 3, W + 3])
    runner.reset([1])
    np.testing.assert_array_equal(runner.count, [W + 3, 0])
    assert not runner.gru_hist[1].any() and runner.gru_hist[0].any()


def test_a_nan_observation_is_refused_and_steps_nothing(native_run, syn_ds):
    ep = syn_ds.episode(int(syn_ds.episode_indices[0]))
    rng = np.random.default_rng(3)
    policy = Policy.load(native_run, backend="numba")
    policy.reset()
    for t in range(5):
        policy.step(_obs(ep, t, rng))
    runner = policy._runner
    before = (runner.count.copy(), runner.obs_hist.copy(), runner.gru_hist.copy())
    bad = _obs(ep, 5, rng)
    bad["joint_vel"][3] = np.nan
    with pytest.raises(LocoDataError, match="NaN or inf in joint_vel.*did not step"):
        policy.step(bad)
    for a, b in zip(before, (runner.count, runner.obs_hist, runner.gru_hist), strict=True):
        np.testing.assert_array_equal(a, b)
    assert runner.step(np.full((1, runner.obs_dim), np.inf, np.float32)) is None


def test_exported_policies_run_without_torch(native_run, tmp_path):
    """Deployment needs no torch: with its import blocked, both exported backends load and step
    (and agree), while the torch backend and training name the extra to install."""
    import json
    import subprocess
    import sys

    from locodata.bc import export_onnx

    export_onnx(native_run)
    script = f"""
import json, sys
sys.modules["torch"] = None  # any import of torch now fails
import numpy as np
from locodata.bc import Policy
from locodata.errors import MissingExtraError
out = {{}}
for backend in ("numba", "onnx"):
    policy = Policy.load({str(native_run)!r}, backend=backend)
    policy.reset()
    out[backend] = [policy.step(np.full(57, 0.1 * t, np.float32)).tolist() for t in range(5)]
for what in ("Policy.load(run)", "from locodata.bc import train"):
    try:
        exec(what, {{"Policy": Policy, "run": {str(native_run)!r}}})
    except MissingExtraError as exc:
        out[what] = str(exc)
print(json.dumps(out))
"""
    done = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True,
                          timeout=300)
    assert done.returncode == 0, done.stderr
    out = json.loads(done.stdout.strip().splitlines()[-1])
    np.testing.assert_allclose(out["numba"], out["onnx"], atol=1e-5)
    for what in ("Policy.load(run)", "from locodata.bc import train"):
        assert "pip install 'locodata[bc]'" in out[what]


def test_numba_backend_needs_an_export(trained_run, tmp_path):
    copy = tmp_path / "run"
    shutil.copytree(trained_run, copy, ignore=shutil.ignore_patterns(NATIVE_NAME))
    with pytest.raises(LocoDataError, match="locodata export .* --native"):
        Policy.load(copy, backend="numba")


def test_unknown_backend_lists_all(trained_run):
    with pytest.raises(LocoDataError, match="torch, onnx, numba"):
        Policy.load(trained_run, backend="tensorrt")


def test_policy_refuses_a_stale_or_foreign_file(native_run, tmp_path):
    run = tmp_path / "run"
    shutil.copytree(native_run, run)
    Policy.load(run, backend="numba")  # current: loads
    good = (run / NATIVE_NAME).read_bytes()
    f = read_native(run / NATIVE_NAME)
    np.savez(run / NATIVE_NAME, params=f["params"][:-5], offs=f["offs"], dims=f["dims"],
             meta=np.array(json.dumps(f["meta"])))  # truncated weights: no silent short views
    with pytest.raises(LocoDataError, match="sizes do not match its dims"):
        Policy.load(run, backend="numba")
    (run / NATIVE_NAME).write_bytes(b"not an npz")
    with pytest.raises(LocoDataError, match="not a locodata compiled policy"):
        Policy.load(run, backend="numba")
    (run / NATIVE_NAME).write_bytes(good)
    with open(run / "model.safetensors", "ab") as fh:  # the run's weights changed since
        fh.write(b" ")
    with pytest.raises(LocoDataError, match="other weights.*--native"):
        Policy.load(run, backend="numba")


def test_an_export_that_fails_its_check_leaves_the_previous_file(native_run, tmp_path,
                                                                  monkeypatch):
    from locodata.bc.deploy import native

    run = tmp_path / "run"
    shutil.copytree(native_run, run)
    before = (run / NATIVE_NAME).read_bytes()
    monkeypatch.setattr(native, "compare_rollout", lambda *a, **k: float("nan"))
    with pytest.raises(LocoDataError, match="disagrees with torch by nan; nothing written"):
        export_native(run)
    assert (run / NATIVE_NAME).read_bytes() == before
    assert sorted(p.name for p in run.iterdir() if "tmp" in p.name) == []
