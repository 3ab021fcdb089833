"""The chunk-parallel forward and the deployed single step equal the step-by-step reference."""

from __future__ import annotations

import pytest
import torch

from locodata.bc import GroqLoco, GroqLocoConfig, PolicyStep, ReferenceRunner
from locodata.errors import LocoDataError

TOL = 1e-5


def ragged_batch(lengths, T, dim, seed=0, extra_starts=()):
    """Obs ``[B, T, dim]``, mask and episode starts; rows padded after their length."""
    g = torch.Generator().manual_seed(seed)
    obs = torch.randn(len(lengths), T, dim, generator=g)
    mask = torch.arange(T)[None] < torch.tensor(lengths)[:, None]
    obs = obs * mask[..., None]
    reset = torch.zeros(len(lengths), T, dtype=torch.bool)
    reset[:, 0] = True
    for row, t in extra_starts:
        reset[row, t] = True
    return obs, mask, reset


def chunked(model, obs, reset, tbptt, warm_reset=False):
    state = model.initial_state(obs.shape[0])
    outs = []
    for k in range(0, obs.shape[1], tbptt):
        a, state = model.forward_chunk(obs[:, k:k + tbptt], state, reset[:, k:k + tbptt])
        outs.append(a)
        state = state.reset() if warm_reset else state.detach()
    return torch.cat(outs, 1)


@pytest.mark.parametrize("window", [100, 7])
def test_chunk_parallel_equals_reference_on_ragged_episodes(window):
    torch.manual_seed(0)
    model = GroqLoco(GroqLocoConfig(window=window))
    # lengths below, at and above W; a row of one step; chunk boundaries not aligned to W
    lengths = [1, 19, 20, 57, 100, 101, 233]
    obs, mask, reset = ragged_batch(lengths, 233, 57, extra_starts=[(6, 130), (5, 47)])
    with torch.no_grad():
        ref, _ = ReferenceRunner(model).run(obs, reset)
        fast = chunked(model, obs, reset, 20)
    err = (ref - fast)[mask].abs().max().item()
    assert err < TOL, err
    # episodes that start inside a chunk really restart: same inputs, same outputs
    with torch.no_grad():
        alone, _ = ReferenceRunner(model).run(obs[6:7, 130:], reset[6:7, 130:])
    assert (alone[0] - fast[6, 130:]).abs().max().item() < TOL


def test_chunk_parallel_equals_reference_with_warmup_resets():
    torch.manual_seed(1)
    model = GroqLoco(GroqLocoConfig())
    obs, mask, reset = ragged_batch([45, 80, 12], 80, 57)
    ref_runner = ReferenceRunner(model)
    outs = []
    with torch.no_grad():
        for k in range(0, 80, 20):
            a, _ = ref_runner.run(obs[:, k:k + 20], reset[:, k:k + 20],
                                  state=ref_runner.initial_state(3))
            outs.append(a)
        fast = chunked(model, obs, reset, 20, warm_reset=True)
    ref = torch.cat(outs, 1)
    assert (ref - fast)[mask].abs().max().item() < TOL


def test_truncated_gradients_equal_reference():
    """One TBPTT chunk after a carried (detached) history: same loss gradient for every weight."""
    torch.manual_seed(2)
    model = GroqLoco(GroqLocoConfig(window=30))
    obs, mask, reset = ragged_batch([70, 55, 64], 70, 57)
    target = torch.randn(3, 70, 12)

    def grads(run_chunks):
        model.zero_grad()
        pred = run_chunks()
        ((pred - target) ** 2 * mask[..., None]).sum().backward()
        return {n: p.grad.clone() for n, p in model.named_parameters()}

    def fast():
        state = model.initial_state(3)
        with torch.no_grad():
            _, state = model.forward_chunk(obs[:, :40], state, reset[:, :40])
            _, state = model.forward_chunk(obs[:, 40:60], state, reset[:, 40:60])
        pred, _ = model.forward_chunk(obs[:, 60:], state.detach(), reset[:, 60:])
        return torch.cat([torch.zeros(3, 60, 12), pred], 1)

    def ref():
        runner = ReferenceRunner(model)
        with torch.no_grad():
            _, state = runner.run(obs[:, :60], reset[:, :60])
        pred, _ = runner.run(obs[:, 60:], reset[:, 60:], state=state.detach())
        return torch.cat([torch.zeros(3, 60, 12), pred], 1)

    g_fast, g_ref = grads(fast), grads(ref)
    for name, g in g_ref.items():
        scale = g.abs().max().item() + 1e-6
        assert (g_fast[name] - g).abs().max().item() / scale < 1e-4, name


@pytest.mark.parametrize("config", [{}, {"emb_dim": 32, "gru_hidden": 48, "window": 7}],
                         ids=["paper", "small-window"])
def test_deployed_step_equals_reference_with_resets(config):
    torch.manual_seed(3)
    model = GroqLoco(GroqLocoConfig(**config))
    mean, std = torch.randn(57), torch.rand(57) + 0.5
    raw = torch.randn(2, 260, 57)
    reset = torch.zeros(2, 260, dtype=torch.bool)
    reset[:, 0] = True
    reset[1, 150] = True
    step = PolicyStep(model, mean, std)
    with torch.no_grad():
        ref, _ = ReferenceRunner(model).run((raw - mean) / std, reset)
        state = step.initial_state(2)
        outs = []
        for t in range(260):
            if reset[1, t] and t:
                for s in state:
                    s[1] = 0.0
            a, *state = step(raw[:, t], *state)
            outs.append(a)
    assert (torch.stack(outs, 1) - ref).abs().max().item() < TOL


def test_positional_embedding_is_the_papers_sinusoid():
    from locodata.bc.training.network import sinusoidal_table

    pe = sinusoidal_table(100, 64)
    assert torch.allclose(pe[7, 2 * 3], torch.sin(torch.tensor(7 / 10000 ** (6 / 64))))
    assert torch.allclose(pe[7, 2 * 3 + 1], torch.cos(torch.tensor(7 / 10000 ** (6 / 64))))


def test_default_architecture_matches_the_paper_table():
    model = GroqLoco(GroqLocoConfig())
    assert model.encoder[0].in_features == 57 and model.encoder[0].out_features == 64
    assert model.obs_attention.heads == 4 and model.window == 100
    assert model.gru.input_size == 128 and model.gru.hidden_size == 64
    assert [m.out_features for m in model.head if isinstance(m, torch.nn.Linear)] == [256, 256, 12]
    assert model.head[0].in_features == 64 + 64 + 64


def test_bad_model_config():
    with pytest.raises(LocoDataError, match="divisible by heads"):
        GroqLocoConfig(emb_dim=30, heads=4)
    with pytest.raises(LocoDataError, match="window must be positive"):
        GroqLocoConfig(window=0)
