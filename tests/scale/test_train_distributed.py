"""`locodata train` under torchrun: two gloo ranks on disjoint episodes train exactly what one
process trains on the same global batch."""

from __future__ import annotations

import json
import os
import subprocess
import sys

import numpy as np
import pytest
import safetensors  # noqa: F401 - the bc extra (in dev) must be installed
import torch

from locodata.bc.checkpoint import load_tensors
from locodata.bc.training import distributed as dd
from locodata.bc.training.config import TrainConfig
from locodata.bc.training.trainer import Trainer
from locodata.errors import LocoDataError

STEPS, BATCH, SEED = 3, 5, 2  # batch 5 over 2 ranks: 3 + 2 episodes, unequal frame counts


@pytest.fixture(scope="module")
def ds(tmp_path_factory):
    from locodata.dataset.synthetic import make_synthetic_dataset

    return make_synthetic_dataset(tmp_path_factory.mktemp("scale") / "ds", robots=["go1", "b2"],
                                  terrains=["flat"], episodes_per_group=4, length=(30, 90),
                                  seed=5)


def _torchrun(nproc: int, *args: str, timeout: float = 300) -> subprocess.CompletedProcess:
    env = {**os.environ, "OMP_NUM_THREADS": "1", "PYTHONUNBUFFERED": "1"}
    cmd = [sys.executable, "-m", "torch.distributed.run", "--standalone",
           f"--nproc_per_node={nproc}", "-m", "locodata", "train", *args]
    return subprocess.run(cmd, env=env, capture_output=True, text=True, timeout=timeout)


def _failure(proc: subprocess.CompletedProcess) -> str:
    """The error lines of a failed torchrun (its own summary hides the ranks' tracebacks)."""
    lines = proc.stderr.splitlines()
    # a rank that aborts in native code (gloo, torch) leaves "terminate called ... what(): ..."
    markers = ("Error", "error:", "terminate called", "what():", "Abort", "gloo")
    errors = [ln for ln in lines if any(m in ln for m in markers)]
    return "\n".join(errors[:20] + ["--- stderr tail:"] + lines[-30:])


def test_rank_shares_are_disjoint_and_batches_split_the_global_batch(ds):
    loaders = [dd.rank_loader(ds, layout="groq57", stats=ds.stats, batch=BATCH, seed=SEED,
                              rank=r, world_size=2) for r in range(2)]
    ids = [set(ld.episode_ids.tolist()) for ld in loaders]
    assert not ids[0] & ids[1] and ids[0] | ids[1] == set(ds.episode_indices.tolist())
    assert [ld.batch_size for ld in loaders] == [3, 2]
    batch = dd.global_batch(loaders, SEED, epoch=0)
    assert batch.obs.shape[0] == BATCH and set(batch.episode_index[:3]) <= ids[0]
    assert set(batch.episode_index[3:]) <= ids[1]
    assert np.array_equal(batch.lengths, batch.mask.sum(1))
    robots = sorted({r for ld in loaders for r in ld.robot_list})
    for b in range(BATCH):  # robot_index follows the union robot list
        assert robots[batch.robot_index[b, 0]] == batch.robot_ids[b]
    with pytest.raises(LocoDataError, match="smaller than world_size"):
        dd.rank_batch_size(1, 0, 2)


def test_torchrun_two_ranks_equal_one_process_on_the_global_batch(ds, tmp_path):
    run = tmp_path / "ddp"
    proc = _torchrun(2, "--data", str(ds.uri), "--out", str(run), "--steps", str(STEPS),
                     "--batch", str(BATCH), "--warmup", "1", "--seed", str(SEED),
                     "--log-every", "1", "--save-every", str(STEPS), "--json")
    assert proc.returncode == 0, _failure(proc)
    report = json.loads(proc.stdout.strip().splitlines()[-1])  # rank 0 alone prints
    metrics = [json.loads(line) for line in (run / "metrics.jsonl").read_text().splitlines()]
    config = json.loads((run / "config.json").read_text())["train"]
    assert config["world_size"] == 2 and [m["epoch"] for m in metrics] == [1, 2, 3]

    # the single-process run on the union of the ranks' batches, from the same initialisation
    torch.set_num_threads(1)
    ref = Trainer(TrainConfig(data=str(ds.uri), out=str(tmp_path / "one"), steps=STEPS,
                              batch=BATCH, warmup=1, seed=SEED))
    loaders = [dd.rank_loader(ref.ds, layout=ref.layout, stats=ref.stats, batch=BATCH,
                              seed=SEED, rank=r, world_size=2) for r in range(2)]
    single = [ref.train_epoch(batch=dd.global_batch(loaders, SEED, e)) for e in range(STEPS)]
    for m, s in zip(metrics, single, strict=True):
        assert m["frames"] == s["frames"] and m["updates"] == s["updates"]
        assert m["loss"] == pytest.approx(s["loss"], rel=1e-5, abs=1e-6)
        assert m["action_mse"] == pytest.approx(s["action_mse"], rel=1e-5)
        assert m["sigma"] == pytest.approx(s["sigma"], rel=1e-5)
    assert report["frames"] == sum(s["frames"] for s in single)
    weights, _ = load_tensors(run / "model.safetensors")
    for name, p in ref.named_parameters():
        torch.testing.assert_close(weights[name], p.detach(), rtol=1e-4, atol=5e-5,
                                   msg=lambda m, n=name: f"{n}: {m}")


def test_distributed_setup_errors_are_one_line(monkeypatch):
    for var in dd.TORCHRUN_VARIABLES:
        monkeypatch.delenv(var, raising=False)
    assert not dd.launched_by_torchrun()
    with pytest.raises(LocoDataError, match="launch with torchrun"):
        dd.init_distributed()
    monkeypatch.setenv("RANK", "0")
    monkeypatch.setenv("WORLD_SIZE", "1")
    monkeypatch.setenv("LOCAL_RANK", "0")
    monkeypatch.setenv("MASTER_ADDR", "127.0.0.1")
    monkeypatch.setenv("MASTER_PORT", "29599")
    with pytest.raises(LocoDataError, match="nccl needs a CUDA device"):
        dd.init_distributed("nccl", "cpu")
    with pytest.raises(LocoDataError, match="unknown distributed backend"):
        dd.init_distributed("mpi")
    if not torch.cuda.is_available():
        with pytest.raises(LocoDataError, match="CUDA is not available"):
            dd.resolve_device("cuda")


@pytest.mark.skipif(not torch.cuda.is_available(), reason="needs a CUDA GPU (NCCL path)")
def test_torchrun_nccl_on_one_gpu_trains(ds, tmp_path):
    proc = _torchrun(1, "--data", str(ds.uri), "--out", str(tmp_path / "gpu"), "--steps", "2",
                     "--batch", "4", "--warmup", "1", "--device", "cuda", "--json")
    assert proc.returncode == 0, _failure(proc)
    assert json.loads(proc.stdout.strip().splitlines()[-1])["epochs"] == 2
