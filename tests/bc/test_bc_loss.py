"""The adaptive loss: the paper's formula, masking, and the learnable scale."""

from __future__ import annotations

import math

import torch

from locodata.bc import AdaptiveLoss


def test_formula_per_dimension():
    loss = AdaptiveLoss(3, delta=0.5)
    with torch.no_grad():
        loss.log_sigma.copy_(torch.tensor([0.0, 0.7, -0.3]))
    pred = torch.tensor([[0.2, -1.0, 3.0]])
    target = torch.tensor([[0.0, 0.5, 3.0]])
    got = loss.elementwise(pred, target)[0]
    cases = zip([0.2, -1.0, 3.0], [0.0, 0.5, 3.0], [0.0, 0.7, -0.3], strict=True)
    for j, (p, t, ls) in enumerate(cases):
        want = math.exp(-ls) * 0.25 * math.log(1 + ((p - t) / 0.5) ** 2) + ls
        assert abs(got[j].item() - want) < 1e-6


def test_masked_mean_ignores_padding():
    loss = AdaptiveLoss(2)
    pred = torch.zeros(1, 3, 2)
    target = torch.tensor([[[1.0, 1.0], [1.0, 1.0], [100.0, -50.0]]])
    mask = torch.tensor([[True, True, False]])
    per = 0.25 * math.log(1 + 4.0)
    assert abs(loss(pred, target, mask).item() - per) < 1e-6
    assert loss(pred, target, torch.zeros(1, 3, dtype=torch.bool)).item() == 0.0


def test_sigma_grows_on_the_noisy_joint():
    torch.manual_seed(0)
    loss = AdaptiveLoss(2)
    opt = torch.optim.Adam(loss.parameters(), lr=0.05)
    target = torch.zeros(256, 2)
    for _ in range(200):
        pred = torch.stack([0.05 * torch.randn(256), 2.0 * torch.randn(256)], 1)
        opt.zero_grad()
        loss(pred, target).backward()
        opt.step()
    quiet, noisy = loss.sigma.tolist()
    assert noisy > 3 * quiet


def test_learned_sigma_is_the_mean_squared_residual_for_small_residuals():
    """The documented reading of σ (docs/bc.md): σ ≈ mean r² (a squared scale) when |r| ≪ δ."""
    torch.manual_seed(0)
    rms = torch.tensor([0.05, 0.1, 0.2])
    r = torch.randn(20000, 3) * rms
    loss = AdaptiveLoss(3)
    opt = torch.optim.Adam(loss.parameters(), lr=0.05)
    for _ in range(600):
        opt.zero_grad()
        loss(r, torch.zeros_like(r)).backward()
        opt.step()
    optimum = (0.25 * torch.log1p((r / 0.5) ** 2)).mean(0)  # δ² log(1 + (r/δ)²), δ = 0.5
    assert torch.allclose(loss.sigma, optimum, rtol=0.05)
    assert torch.allclose(loss.sigma[:2], (r[:, :2] ** 2).mean(0), rtol=0.1)
    assert (loss.sigma < 0.5 * rms).all()  # far below the RMS itself
