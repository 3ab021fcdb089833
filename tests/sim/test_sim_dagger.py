"""DAgger rounds: each round's student drives, the expert labels, the union trains the next."""

from __future__ import annotations

import json

import pytest

import locodata
from locodata.cli import main
from locodata.errors import LocoDataError
from locodata.paper.dagger import DaggerPlan

TRAIN = {"steps": 2, "batch": 2, "warmup": 1, "layout": "groq57_applied", "save_every": 2,
         "log_every": 1, "model": {"emb_dim": 16, "gru_hidden": 16, "mlp_hidden": 32}}


def run(pool, out, **train):
    return main(["dagger", "--pool", str(pool), "--out", str(out), "--rounds", "2", "--betas",
                 "0.5,0", "--episodes", "2", "--train", json.dumps({**TRAIN, **train})])


def test_two_rounds_aggregate_and_resume(tmp_path, capsys):
    import torch

    torch.set_num_threads(1)
    pool = tmp_path / "pool"
    assert main(["collect", "--out", str(pool), "--robots", "go1", "--terrains", "flat",
                 "--episodes", "2", "--seconds", "1", "--seed", "3"]) == 0
    out = tmp_path / "loop"
    assert run(pool, out) == 0
    for k, beta in ((1, 0.5), (2, 0.0)):
        round_pool = locodata.open(out / f"round-{k}" / "pool")
        stored = round_pool.manifest.extra["collect"]
        assert stored["beta"] == beta and stored["student"]["run"] == str(out / f"round-{k-1}"
                                                                          / "run")
        assert "driver" in round_pool.features
        data = locodata.open(out / f"round-{k}" / "data")
        assert data.num_episodes == 2 + 2 * k  # the expert pool and every round so far
        assert (out / f"round-{k}" / "run" / "report.json").exists()
    weights = (out / "round-2" / "run" / "model.safetensors").read_bytes()
    capsys.readouterr()
    assert run(pool, out) == 0  # a rerun reuses every stage
    assert "round 2: " + str(out / "round-2" / "run") + " is trained (reused)" in \
        capsys.readouterr().out
    assert (out / "round-2" / "run" / "model.safetensors").read_bytes() == weights
    assert run(pool, out, steps=3) == 1  # other training options: refused, nothing redone
    assert "round 0's training run made from other inputs" in capsys.readouterr().err


def test_plans_and_pools_are_checked(tmp_path, capsys):
    with pytest.raises(LocoDataError, match="2 round.s. need 2 beta"):
        DaggerPlan(rounds=2, betas=(0.5,), episodes=4)
    with pytest.raises(LocoDataError, match="in \\[0, 1\\]"):
        DaggerPlan(rounds=1, betas=(1.5,), episodes=4)
    assert main(["dagger", "--pool", str(tmp_path / "none"), "--out", str(tmp_path / "o"),
                 "--rounds", "1", "--betas", "0.5", "--train", json.dumps(TRAIN)]) == 1
    assert "is not a dataset" in capsys.readouterr().err
