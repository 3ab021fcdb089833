"""The attention-weight accessor (locodata.bc.deploy.attention) matches the deployed policy."""

from __future__ import annotations

import numpy as np
import pytest
import torch  # noqa: F401 - the bc extra (in dev) must be installed
from tests_eval_helpers import TINY_WINDOW

from locodata.bc import Policy
from locodata.bc.checkpoint import load_model
from locodata.bc.deploy.attention import attention_weights, run_attention_weights


def test_weights_come_from_the_same_computation_as_the_policy(tiny_run):
    policy = Policy.load(tiny_run)
    rng = np.random.default_rng(0)
    steps = TINY_WINDOW + 9
    x = rng.normal(size=(steps, policy.obs_dim)).astype(np.float32)
    policy.reset()
    actions = np.stack([policy.step(x[t]) for t in range(steps)])
    w = run_attention_weights(tiny_run, x)
    np.testing.assert_allclose(w["action"], actions, atol=1e-5)
    heads = policy.config["model"]["heads"]
    for block in ("obs", "gru"):
        assert w[block].shape == (steps, heads, TINY_WINDOW)
        np.testing.assert_allclose(w[block].sum(-1), 1.0, atol=1e-5)
        for t in range(TINY_WINDOW - 1):  # ages before the episode start get nothing
            assert np.all(w[block][t, :, t + 1:] == 0.0)
            assert np.all(w[block][t, :, : t + 1] > 0.0)
    assert w["obs"][0, :, 0] == pytest.approx(np.ones(heads))


def test_batched_episodes_match_single_ones(tiny_run):
    model, _, mean, std = load_model(tiny_run)
    x = np.random.default_rng(1).normal(size=(2, 15, mean.shape[0])).astype(np.float32)
    both = attention_weights(model, x)
    for b in range(2):
        one = attention_weights(model, x[b])
        for key in ("obs", "gru", "action"):
            np.testing.assert_allclose(both[key][b], one[key], atol=1e-6)


def test_wrong_width_is_a_clear_error(tiny_run):
    from locodata.errors import LocoDataError

    with pytest.raises(LocoDataError, match="do not fit the model"):
        run_attention_weights(tiny_run, np.zeros((5, 3), np.float32))
