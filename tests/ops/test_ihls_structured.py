"""Tests of the Kronecker-structured Gram: ihls_solve on EpipolarRows vs the dense rows."""

from __future__ import annotations

import pytest
import torch
from ihls_problems import CASES, TIGHT, epipolar_points, objective

from twoview.ops import EpipolarRows, ihls, ihls_solve
from twoview.ops._ihls_rows import DenseGram, KroneckerGram


def _design(x0: torch.Tensor, x1: torch.Tensor, gamma: torch.Tensor | None = None):
    ones = torch.ones_like(x0[..., :1])
    h0, h1 = torch.cat((x0, ones), -1), torch.cat((x1, ones), -1)
    A = (h1[..., :, None] * h0[..., None, :]).flatten(-2)
    return A if gamma is None else A * gamma[..., None]


def test_tables_reproduce_design_matrix_gram_and_residual():
    gen = torch.Generator().manual_seed(0)
    x0, x1 = (torch.randn(3, 50, 2, dtype=torch.float64, generator=gen) for _ in range(2))
    gamma = torch.rand(3, 50, dtype=torch.float64, generator=gen)
    eps = torch.tensor([1e-6, 1e-4, 1.0], dtype=torch.float64)
    tab = KroneckerGram(x0, x1, gamma, eps)
    A = _design(x0, x1, gamma)
    torch.testing.assert_close(EpipolarRows(x0, x1, gamma).dense(), A, rtol=0, atol=0)
    w = torch.rand(3, 1, 50, dtype=torch.float64, generator=gen)
    torch.testing.assert_close(tab.gram(w), (A * w.mT).mT @ A, rtol=1e-13, atol=1e-13)
    dense = DenseGram(A, eps)
    torch.testing.assert_close(tab.gram(w), dense.gram(w), rtol=1e-13, atol=1e-13)
    f = torch.randn(3, 9, dtype=torch.float64, generator=gen)
    torch.testing.assert_close(tab.residual(f)[:, 0] * eps.sqrt()[:, None],
                               (A @ f[..., None])[..., 0], rtol=1e-13, atol=1e-13)
    torch.testing.assert_close(tab.residual(f), dense.residual(f), rtol=1e-13, atol=1e-13)
    # a subset is the tables of its pairs
    keep = torch.tensor([True, False, True])
    torch.testing.assert_close(tab.subset(keep).gram(w[keep]), tab.gram(w)[keep])


class TestSameSolutionAsDense:
    @pytest.mark.parametrize("case", CASES)
    def test_plain(self, case):
        seed, batch, n, ratio, noise, p, eps = case
        x0, x1 = epipolar_points(seed, batch, n, ratio, noise)
        gamma = 0.5 + torch.rand(batch, n, dtype=torch.float64,
                                 generator=torch.Generator().manual_seed(seed))
        A = _design(x0, x1, gamma)
        dense = ihls_solve(A, p, eps, **TIGHT)
        fast = ihls_solve(EpipolarRows(x0, x1, gamma), p, eps, **TIGHT)
        assert bool(dense.converged.all()) and bool(fast.converged.all())
        assert float((fast.f - dense.f).abs().max()) < 1e-8
        ref = objective(A, dense.f, p, eps)
        assert float(((objective(A, fast.f, p, eps) - ref).abs() / ref).max()) < 1e-10
        assert bool((fast.kkt_residual <= 1e-13).all())
        # one loop: the same steps, only Gamma is built differently
        assert abs(float(fast.iterations.double().mean())
                   - float(dense.iterations.double().mean())) <= 0.1 * float(
            dense.iterations.double().mean()) + 2

    def test_default_tolerance_same_accuracy(self):
        x0, x1 = epipolar_points(5, 6, 400, 0.3, 1e-3)
        A = _design(x0, x1)
        dense = ihls_solve(A, 0.5, 1e-6)
        fast = ihls_solve(EpipolarRows(x0, x1))
        assert dense.converged.tolist() == fast.converged.tolist()
        ok = dense.converged  # pairs stopped by max_iters are mid-way and not comparable
        assert int(ok.sum()) >= 2
        ref = objective(A[ok], dense.f[ok], 0.5, 1e-6)
        rel = (objective(A[ok], fast.f[ok], 0.5, 1e-6) - ref).abs() / ref
        assert float(rel.max()) < 1e-9


def test_objective_never_increases():
    """The output with max_iters=k is the k-th iterate (deterministic solve)."""
    x0, x1 = epipolar_points(3, 6, 300, 0.4, 1e-3)
    A = _design(x0, x1)
    values = torch.stack([
        objective(A, ihls_solve(EpipolarRows(x0, x1), 0.5, 1e-6, max_iters=k, tol=0.0).f,
                  0.5, 1e-6)
        for k in range(0, 60)
    ])
    increase = (values[1:] - values[:-1]) / values[:-1]
    assert float(increase.max()) <= 1e-13
    assert bool((values[-1] < values[0]).all())


@pytest.mark.parametrize("mode", ["implicit", "unrolled"])
@pytest.mark.parametrize("p", [0.5, 1.0])
def test_gradients_equal_dense_path(p, mode):
    x0, x1 = epipolar_points(7, 2, 20, 0.2, 1e-2)
    gamma = 0.5 + torch.rand(2, 20, dtype=torch.float64, generator=torch.Generator().manual_seed(2))
    cot = torch.randn(2, 9, dtype=torch.float64, generator=torch.Generator().manual_seed(0))
    grads = []
    for fast in (False, True):
        leaves = [t.clone().requires_grad_(True) for t in (x0, x1, gamma)]
        p_t = torch.tensor(p, dtype=torch.float64, requires_grad=True)
        eps_t = torch.tensor(1e-4, dtype=torch.float64, requires_grad=True)
        rows = EpipolarRows(*leaves) if fast else _design(*leaves)
        out = ihls(rows, p_t, eps_t, backward=mode, **TIGHT)
        grads.append(torch.autograd.grad((out * cot).sum(), [*leaves, p_t, eps_t]))
    for name, g_fast, g_dense in zip(("x0", "x1", "weights", "p", "eps"), grads[1], grads[0]):
        rel = float((g_fast - g_dense).norm() / g_dense.norm())
        assert rel < 1e-6, f"d/d{name}: relative difference {rel:.2e}"


def test_float32_in_float32_out():
    x0, x1 = epipolar_points(1, 2, 80, 0.2, 1e-3)
    res = ihls_solve(EpipolarRows(x0.float(), x1.float()))
    assert res.f.dtype == torch.float32 and res.f.shape == (2, 9)
    torch.testing.assert_close(res.f.double(), ihls_solve(EpipolarRows(x0, x1)).f,
                               atol=1e-5, rtol=0)


@pytest.mark.parametrize("case", ["few_rows", "zero_weights"])
def test_degenerate_pair_flagged_not_nan(case):
    x0, x1 = epipolar_points(3, 2, 20, 0.2, 1e-2)
    gamma = torch.ones(2, 20, dtype=torch.float64)
    gamma[1, (5 if case == "few_rows" else 0):] = 0.0
    gamma.requires_grad_(True)
    res = ihls_solve(EpipolarRows(x0, x1, gamma), 0.5, 1e-4, **TIGHT)
    assert res.converged.tolist() == [True, False]
    assert res.degenerate.tolist() == [False, True]
    assert bool(torch.isfinite(res.f).all())
    res.f.sum().backward()
    assert bool(torch.isfinite(gamma.grad).all()) and float(gamma.grad[1].abs().max()) == 0.0
    alone = ihls_solve(EpipolarRows(x0[:1], x1[:1], gamma[:1].detach()), 0.5, 1e-4, **TIGHT)
    torch.testing.assert_close(res.f[0], alone.f[0])


class TestBadInput:
    def test_messages_name_the_problem(self):
        x0, x1 = epipolar_points(0, 2, 20, 0.0, 1e-3)

        def solve(*args, **kw):
            return ihls_solve(EpipolarRows(*args), **kw)

        with pytest.raises(ValueError, match=r"x0 must have shape \(B, N, 2\)"):
            solve(x0[..., :1], x1)
        with pytest.raises(ValueError, match="x0 and x1 must have the same shape"):
            solve(x0, x1[:, :10])
        bad = x1.clone()
        bad[0, 3, 1] = float("nan")
        with pytest.raises(ValueError, match="x1 contains non-finite"):
            solve(x0, bad)
        with pytest.raises(ValueError, match=r"weights must have shape \(2, 20\)"):
            solve(x0, x1, torch.ones(2, 19, dtype=torch.float64))
        with pytest.raises(ValueError, match="weights contain non-finite"):
            solve(x0, x1, torch.full((2, 20), float("inf")))
        with pytest.raises(ValueError, match="f0 must have shape"):
            solve(x0, x1, f0=torch.ones(2, 8))
        with pytest.raises(ValueError, match=r"p must lie in \(0, 2\]"):
            solve(x0, x1, p=2.5)
        with pytest.raises(ValueError, match="eps must be > 0"):
            solve(x0, x1, eps=-1.0)
        with pytest.raises(ValueError, match="max_iters must be >= 0"):
            solve(x0, x1, max_iters=-1)
