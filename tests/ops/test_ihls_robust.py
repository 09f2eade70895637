"""Tests of the IHLS formulas: robust weight (fast forms), its slope, the KKT residual."""

from __future__ import annotations

import pytest
import torch
from ihls_problems import batch_problem

from twoview.ops import robust_weights
from twoview.ops._ihls_backward import stationarity
from twoview.ops._ihls_robust import RobustWeight, relative_kkt, weight_and_slope


@pytest.mark.parametrize("p", [0.5, 1.0, 2.0, 0.3, 1.7])
def test_fast_weights_match_reference(p):
    gen = torch.Generator().manual_seed(0)
    r = torch.randn(3, 2, 500, dtype=torch.float64, generator=gen) * torch.logspace(
        -6, 1, 500, dtype=torch.float64)
    p_b = torch.full((3,), p, dtype=torch.float64)
    eps_b = torch.tensor([1e-6, 1e-4, 1e-2], dtype=torch.float64)
    weigh = RobustWeight(p_b)
    assert weigh.p_value == p
    ref_w = robust_weights(r.reshape(3, -1), p_b, eps_b).reshape(r.shape)
    t = r / eps_b.sqrt()[:, None, None]  # the loop weighs scaled residuals
    with torch.no_grad():  # the in-place form of the loop
        torch.testing.assert_close(weigh(t.clone()), ref_w, rtol=1e-14, atol=0)
    torch.testing.assert_close(weigh(t.clone()), ref_w, rtol=1e-14, atol=0)
    direct = (1 + r.square() / eps_b[:, None, None]) ** ((p - 2) / 2)
    torch.testing.assert_close(ref_w, direct, rtol=1e-13, atol=0)


def test_mixed_p_uses_general_form():
    weigh = RobustWeight(torch.tensor([0.5, 1.0], dtype=torch.float64))
    assert weigh.p_value is None


@pytest.mark.parametrize("p", [0.5, 0.3, 1.0, 2.0])
def test_slope_is_the_second_derivative(p):
    """phi'(r) = eps / p * d^2/dr^2 (1 + r^2/eps)^(p/2), by autograd."""
    eps = torch.tensor([1e-6, 1e-3], dtype=torch.float64)
    r = torch.randn(2, 300, dtype=torch.float64,
                    generator=torch.Generator().manual_seed(1)) * torch.logspace(
        -5, 0, 300, dtype=torch.float64)
    p_b = torch.full((2,), p, dtype=torch.float64)
    x = r.clone().requires_grad_(True)
    loss = (1.0 + x.square() / eps[:, None]) ** (p / 2)
    (d1,) = torch.autograd.grad(loss.sum(), x, create_graph=True)
    (d2,) = torch.autograd.grad(d1.sum(), x)
    w, slope = weight_and_slope(r, p_b, eps)
    torch.testing.assert_close(w, robust_weights(r, p_b, eps), rtol=1e-14, atol=0)
    # the autograd reference loses relative accuracy where the slope is tiny (large s)
    torch.testing.assert_close(slope, d2 * eps[:, None] / p, rtol=1e-8, atol=1e-14)


def test_relative_kkt_is_the_scaled_stationarity():
    A, _ = batch_problem(0, batch=3, n=60, outlier_ratio=0.2, noise=1e-3)
    p = torch.full((3,), 0.5, dtype=torch.float64)
    eps = torch.full((3,), 1e-4, dtype=torch.float64)
    f = torch.nn.functional.normalize(torch.randn(3, 9, dtype=torch.float64), dim=-1)
    w = robust_weights(torch.einsum("bnd,bd->bn", A, f), p, eps)
    gram = torch.einsum("bnd,bn,bne->bde", A, w, A)
    trace = torch.diagonal(gram, dim1=-2, dim2=-1).sum(-1)
    torch.testing.assert_close(relative_kkt(gram, f),
                               stationarity(A, p, eps, f).norm(dim=-1) / trace)
    assert bool((relative_kkt(gram, f) > 0).all())
