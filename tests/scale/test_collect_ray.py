"""`locodata collect --backend ray` on a local Ray instance (2 CPUs): the local backend's arrays,
retried failures, in-order commits and resume."""

from __future__ import annotations

import json
import os
import sys
from pathlib import Path

import mujoco  # noqa: F401 - the sim extra (in dev) must be installed
import numpy as np
import pytest
import ray

import locodata
from locodata.cli import main
from locodata.collect.collection import collect
from locodata.collect.config import CollectError, episode_seed

HERE = Path(__file__).parent
ARGS = dict(robots="go1", terrains="flat", episodes=3, seconds=1.0, pushes=True, seed=11)
CLI_ARGS = ["--robots", "go1", "--terrains", "flat", "--episodes", "3", "--seconds", "1",
            "--pushes", "--seed", "11"]
SEEDS = [episode_seed(11, "go1", "flat", k) for k in range(3)]


@pytest.fixture(scope="module")
def flaky(tmp_path_factory):
    """The flaky expert registered here (for argument checks) and its plan folder."""
    folder = tmp_path_factory.mktemp("flaky")
    os.environ["LOCODATA_FLAKY_DIR"] = str(folder)
    import ray_flaky

    ray_flaky.register()
    yield ray_flaky
    os.environ.pop("LOCODATA_FLAKY_DIR", None)


@pytest.fixture(scope="module")
def cluster(flaky):
    path = os.pathsep.join(p for p in (str(HERE), os.environ.get("PYTHONPATH", "")) if p)
    runtime_env = {  # the workers register the flaky expert at start-up
        "env_vars": {"PYTHONPATH": path, "LOCODATA_FLAKY_DIR": os.environ["LOCODATA_FLAKY_DIR"]},
        "worker_process_setup_hook": "ray_flaky.register",
    }
    ray.init(num_cpus=2, object_store_memory=100 * 2**20, include_dashboard=False,
             logging_level="warning", log_to_driver=False, runtime_env=runtime_env)
    yield ray
    ray.shutdown()


@pytest.fixture(scope="module")
def local(tmp_path_factory):
    out = tmp_path_factory.mktemp("local") / "pool"
    collect(out, **ARGS, expert="trot")
    return locodata.open(out)


def assert_same_dataset(a, b) -> None:
    assert a.episodes.to_pylist() == b.episodes.to_pylist()
    for i in range(a.num_episodes):
        ea, eb = a.episode(i), b.episode(i)
        assert ea.keys() == eb.keys()
        for k in ea:
            assert np.array_equal(ea[k], eb[k]), (i, k)


def test_cli_ray_backend_equals_local_despite_a_crash_and_an_error(cluster, flaky, local,
                                                                  tmp_path, capsys):
    flaky.set_plan({SEEDS[0]: "crash", SEEDS[1]: "raise"})
    out = tmp_path / "pool"
    assert main(["collect", *CLI_ARGS, "--expert", "flaky", "--backend", "ray",
                 "--out", str(out), "--json"]) == 0
    summary = json.loads(capsys.readouterr().out)
    assert summary["episodes"] == 3 and summary["written"] == 3
    assert [flaky.attempts(s) for s in SEEDS] == [2, 2, 0]  # died once, raised once, retried
    ds = locodata.open(out)
    assert locodata.validate(out, deep=True) == []
    assert_same_dataset(ds, local)


def test_a_task_that_keeps_failing_stops_in_order_and_resume_completes(cluster, flaky, local,
                                                                        tmp_path):
    flaky.set_plan({SEEDS[1]: "always"})
    out = tmp_path / "pool"
    with pytest.raises(CollectError, match=r"episode 1 \(go1, flat, #1, seed \d+\) failed after"
                                           r" 2 attempt\(s\) on Ray: RuntimeError: planned"):
        collect(out, **ARGS, expert="flaky", backend="ray", ray_options={"max_retries": 1})
    assert flaky.attempts(SEEDS[1]) == 2
    assert locodata.open(out).num_episodes == 1  # episode 0 committed, nothing after the failure
    flaky.set_plan({})
    summary = collect(out, **ARGS, expert="flaky", backend="ray", resume=True)
    assert summary.skipped == 1 and summary.episodes == 2
    assert_same_dataset(locodata.open(out), local)
    assert cluster.is_initialized()  # a Ray the caller started is left running


def test_an_initialised_ray_refuses_another_address(cluster, tmp_path):
    with pytest.raises(CollectError, match="already initialised"):
        collect(tmp_path / "pool", **ARGS, backend="ray", address="127.0.0.1:6379")
    assert not (tmp_path / "pool").exists()


def test_backend_errors_are_one_line_and_write_nothing(tmp_path, capsys, monkeypatch):
    out = tmp_path / "pool"
    assert main(["collect", *CLI_ARGS, "--out", str(out), "--backend", "spark"]) == 1
    assert "unknown backend 'spark'" in capsys.readouterr().err
    assert main(["collect", *CLI_ARGS, "--out", str(out), "--address", "auto"]) == 1
    assert "need backend 'ray'" in capsys.readouterr().err
    monkeypatch.setitem(sys.modules, "ray", None)  # as if the extra were not installed
    assert main(["collect", *CLI_ARGS, "--out", str(out), "--backend", "ray"]) == 1
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "pip install 'locodata[ray]'" in err
    assert not out.exists()
