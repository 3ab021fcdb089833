"""Student-in-the-loop collection: the student drives with probability 1 - beta per step, the
expert labels every state; the stored label is the expert's, the applied action the mixture."""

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
from locodata.experts.registry import make_expert
from locodata.sim.env import LocoEnv

ARGS = dict(robots="go1", terrains="flat", episodes=2, seconds=1.0, seed=4, noise=0.0)
SIGNALS = ("joint_pos", "joint_vel", "projected_gravity", "base_ang_vel", "command")


@pytest.fixture(scope="module")
def student(tmp_path_factory):
    import torch

    from locodata.bc import TrainConfig, train

    torch.set_num_threads(1)
    root = tmp_path_factory.mktemp("student")
    ds = make_synthetic_dataset(root / "ds", robots=["go1"], terrains=["flat"],
                                episodes_per_group=4, length=(30, 60), seed=1, privileged=True)
    out = root / "run"
    train(TrainConfig(data=str(ds.uri), out=str(out), steps=2, batch=4, warmup=1,
                      model={"emb_dim": 16, "gru_hidden": 16, "mlp_hidden": 32},
                      layout="groq57_applied", save_every=2, log_every=2))
    return out


def arrays(path):
    ds = locodata.open(path)
    return ds, [ds.episode(int(i)) for i in ds.episode_indices]


def test_beta_one_reproduces_plain_collection(student, tmp_path):
    collect(tmp_path / "plain", **ARGS, workers=0)
    collect(tmp_path / "mixed", CollectConfig.build(**ARGS, student=student, beta=1.0), workers=0)
    _, plain = arrays(tmp_path / "plain")
    ds, mixed = arrays(tmp_path / "mixed")
    for a, b in zip(plain, mixed, strict=True):
        for key in a:
            assert np.array_equal(a[key], b[key]), key
        assert not b["driver"].any()
    extra = json.loads(ds.episodes["extra"][0].as_py())
    assert extra["student"]["run"] == str(student.resolve()) and extra["student"]["beta"] == 1.0
    assert len(extra["student"]["weights_sha256"]) == 64


def test_labels_are_the_experts_on_the_visited_states(student, tmp_path):
    from locodata.bc import Policy

    out = tmp_path / "dagger"
    collect(out, CollectConfig.build(**ARGS, student=student, beta=0.5), workers=0)
    ds, episodes = arrays(out)
    assert not [p for p in locodata.validate(out) if p.severity == "error"]
    both = set()
    for row, ep in zip(ds.episode_rows(), episodes, strict=True):
        both |= set(ep["driver"].tolist())
        # replay the applied actions; the expert and the student act on every visited state
        env = LocoEnv("go1", "flat", command=row["command"], episode_seconds=1.0,
                      action_noise=0.0)
        expert = make_expert("auto", env.robot, env.terrain)
        policy = Policy.load(student, robot=env.robot)
        obs, info = env.reset(seed=int(row["seed"]), options={"command": row["command"]})
        expert.reset(env.robot, env.terrain, seed=int(row["seed"]))
        policy.reset()
        for t in range(len(ep["action"])):
            label = expert.act(obs, info["privileged"])
            own = policy.step({k: np.asarray(obs[k], np.float32) for k in SIGNALS})
            np.testing.assert_allclose(ep["action"][t], label, atol=1e-6)
            np.testing.assert_allclose(ep["action_applied"][t],
                                       own if ep["driver"][t] else label, atol=1e-6)
            policy.record_applied(ep["action_applied"][t])
            obs, _, terminated, truncated, info = env.step(ep["action_applied"][t])
            if terminated or truncated:
                break
    assert both == {0, 1}  # both drove


def test_beta_zero_records_the_experts_labels_on_the_students_states(student, tmp_path):
    out = tmp_path / "student-only"
    collect(out, CollectConfig.build(**ARGS, student=student, beta=0.0), workers=0)
    _, episodes = arrays(out)
    for ep in episodes:
        assert ep["driver"].all()
        assert not np.allclose(ep["action"], ep["action_applied"])  # labels are not the student's


def test_a_searching_expert_and_bad_inputs_are_refused(student, tmp_path, capsys):
    with pytest.raises(CollectError, match="rewinds its episodes to search, so it cannot label"):
        CollectConfig.build("go1", "stairs:0.17", episodes=1, expert="stairs", student=student)
    with pytest.raises(CollectError, match=r"beta must be in \[0, 1\]"):
        CollectConfig.build(**ARGS, student=student, beta=1.5)
    assert main(["collect", "--robots", "go1", "--terrains", "flat", "--out",
                 str(tmp_path / "x"), "--student", str(tmp_path)]) == 1
    assert "not a locodata training run" in capsys.readouterr().err
    assert not (tmp_path / "x").exists()


def test_resume_keeps_the_student(student, tmp_path):
    config = CollectConfig.build(**{**ARGS, "episodes": 3}, student=student, beta=0.5)
    out = tmp_path / "pool"

    collect_interrupted(out, config)
    assert CollectConfig.resumed_from(out) == config
    summary = collect(out, CollectConfig.resumed_from(out), workers=0, resume=True)
    assert summary.skipped == 1 and summary.episodes == 2
    full = tmp_path / "full"
    collect(full, config, workers=0)
    _, a = arrays(out)
    _, b = arrays(full)
    assert all(np.array_equal(x["action_applied"], y["action_applied"])
               for x, y in zip(a, b, strict=True))
