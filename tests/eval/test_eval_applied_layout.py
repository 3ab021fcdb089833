"""A run trained with ``groq57_applied`` deploys with its own outputs as the action history."""

from __future__ import annotations

import numpy as np
import pytest

pytest.importorskip("torch")

from tests_eval_helpers import TINY_MODEL, TINY_WINDOW  # noqa: E402


@pytest.fixture(scope="module")
def applied_run(tmp_path_factory):
    import torch

    from locodata.bc import TrainConfig, train
    from locodata.dataset.synthetic import make_synthetic_dataset

    root = tmp_path_factory.mktemp("applied")
    ds = make_synthetic_dataset(root / "ds", robots=("go1", "stoch3"), terrains=("flat",),
                                length=(20, 30), privileged=True, seed=3)
    torch.set_num_threads(1)
    out = root / "run"
    train(TrainConfig(data=str(ds.root), out=str(out), steps=2, batch=4, warmup=1,
                      window=TINY_WINDOW, model=TINY_MODEL, layout="groq57_applied",
                      save_every=2, log_every=1))
    return out


def test_the_run_feeds_back_its_own_actions(applied_run):
    from locodata.bc.deploy.policy import Policy
    from locodata.eval.evaluate import check_run

    cfg = check_run(applied_run)
    assert cfg["layout"]["name"] == "groq57_applied"
    assert cfg["obs_names"][24] == "action_applied@-1.FL_abduction"
    policy = Policy.load(applied_run, robot="go1")
    assert policy._builder.signals == ["joint_pos", "joint_vel", "projected_gravity",
                                       "base_ang_vel", "command"]
    rng = np.random.default_rng(0)
    obs = {"joint_pos": rng.normal(size=12), "joint_vel": rng.normal(size=12),
           "projected_gravity": np.array([0.0, 0.0, -1.0]), "base_ang_vel": np.zeros(3),
           "command": np.array([1.0, 0.0, 0.0])}
    policy.reset()
    first = policy.step(obs)
    second_vec = policy._builder.build(obs)[0]
    np.testing.assert_allclose(second_vec[24:36], first, atol=1e-6)
    np.testing.assert_array_equal(second_vec[36:48], 0.0)


def test_the_run_evaluates_closed_loop(applied_run):
    from locodata.eval.evaluate import evaluate

    res = evaluate(applied_run, robots="go1", terrains="flat", episodes=1, seconds=0.2,
                   attention="none")
    assert res.config["layout"] == "groq57_applied"
    assert res.episodes[0].steps >= 1
