"""demo / reproduce reuse a finished stage only when it was made from the same inputs."""

from __future__ import annotations

import json

import pytest

from locodata.paper.pipeline import DEMO_SETTING, Reporter, run_pipeline, scale_named
from locodata.paper.stage_keys import STAGE_FILE, StageMismatchError


class _Log(Reporter):
    def __init__(self) -> None:
        self.lines: list[str] = []

    def stage(self, name: str, detail: str = "", total: int | None = None) -> None:
        self.lines.append(f"{name}: {detail}")

    def info(self, message: str) -> None:
        self.lines.append(message)


def _scale(**overrides):
    base = dict(flat_episodes=1, flat_seconds=3.0, noise=0.0, train_steps=2, train_batch=2,
                warmup=1, window=8,
                model={"emb_dim": 8, "gru_hidden": 8, "mlp_hidden": 16, "heads": 2},
                eval_robots="go1", eval_terrains="flat", eval_batch=1)
    return scale_named("demo", **{**base, **overrides})


@pytest.fixture(scope="module")
def finished(tmp_path_factory):
    root = tmp_path_factory.mktemp("pipeline")
    run_pipeline([DEMO_SETTING], _scale(), root, workers=0, plots=False, reporter=_Log())
    return root


def test_a_rerun_with_the_same_inputs_reuses_every_stage(finished):
    log = _Log()
    outcomes, _ = run_pipeline([DEMO_SETTING], _scale(), finished, workers=0, plots=False,
                               reporter=log)
    assert any("reusing the finished run" in line for line in log.lines)
    assert any(line.startswith("eval setting demo: reusing") for line in log.lines)
    stored = json.loads((finished / "run-demo" / STAGE_FILE).read_text())
    assert stored["inputs"]["config"]["steps"] == 2 and len(stored["key"]) == 16
    assert outcomes[0].results.cell("go1", "flat").episodes == 1


def test_a_rerun_with_other_training_inputs_is_refused(finished):
    with pytest.raises(StageMismatchError, match=r"run-demo: a training run of setting demo"
                                                 r" made from other inputs.*delete run-demo"):
        run_pipeline([DEMO_SETTING], _scale(train_steps=3), finished, workers=0, plots=False,
                     reporter=_Log())


def test_a_rerun_with_another_protocol_is_refused_at_the_evaluation(finished):
    with pytest.raises(StageMismatchError, match=r"eval-demo: an evaluation of setting demo"):
        run_pipeline([DEMO_SETTING], _scale(eval_episodes=2), finished, workers=0,
                     plots=False, reporter=_Log())


def test_the_training_stage_key_ignores_the_schedule_under_the_constant_rate():
    pytest.importorskip("torch")
    from locodata.bc.training.config import TrainConfig
    from locodata.paper.pipeline import stage_config

    constant = stage_config(TrainConfig(data="d", out="o", threads=1))
    # the keys of runs made before the schedule existed: no schedule fields, no paths/threads
    assert not {"lr_schedule", "lr_final", "sampling", "burn_in"} & set(constant)
    assert not {"data", "out", "threads", "save_every", "log_every"} & set(constant)
    cosine = stage_config(TrainConfig(data="d", out="o", lr_schedule="cosine"))
    assert cosine["lr_schedule"] == "cosine" and cosine["lr_final"] == 1e-5
    windows = stage_config(TrainConfig(data="d", out="o", sampling="windows"))
    assert windows["sampling"] == "windows" and windows["burn_in"] == 100
