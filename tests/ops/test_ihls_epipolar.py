"""Tests of the Kronecker-structured epipolar fast path ihls_solve_epipolar."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from ihls_problems import hartley, two_view_problem

from twoview.ops import _ihls_epipolar as epi
from twoview.ops import ihls, ihls_solve, ihls_solve_epipolar

TIGHT = {"max_iters": 20000, "tol": 1e-13}
CASES = [  # seed, batch, n, outlier ratio, noise, p, eps (those of test_ihls_accelerate)
    (0, 8, 200, 0.2, 1e-3, 0.5, 1e-6),
    (1, 6, 300, 0.3, 1e-2, 0.5, 1e-4),
    (2, 8, 200, 0.2, 1e-3, 1.0, 1e-6),
    (4, 8, 100, 0.1, 1e-2, 0.25, 1e-4),
]


def _points(seed: int, batch: int, n: int, ratio: float, noise: float):
    rng = np.random.default_rng(seed)
    problems = [two_view_problem(rng, n, ratio, noise) for _ in range(batch)]
    x0 = torch.from_numpy(np.stack([hartley(pr["x0"])[0] for pr in problems]))
    x1 = torch.from_numpy(np.stack([hartley(pr["x1"])[0] for pr in problems]))
    return x0, x1


def _design(x0: torch.Tensor, x1: torch.Tensor, gamma: torch.Tensor | None = None):
    ones = torch.ones_like(x0[..., :1])
    h0, h1 = torch.cat((x0, ones), -1), torch.cat((x1, ones), -1)
    A = (h1[..., :, None] * h0[..., None, :]).flatten(-2)
    return A if gamma is None else A * gamma[..., None]


def _objective(A, f, p, eps):
    r = (A @ f.double()[..., None])[..., 0]
    return ((r.square() + eps) ** (p / 2)).sum(-1)


def test_tables_reproduce_design_matrix_gram_and_residual():
    gen = torch.Generator().manual_seed(0)
    x0, x1 = (torch.randn(3, 50, 2, dtype=torch.float64, generator=gen) for _ in range(2))
    gamma = torch.rand(3, 50, dtype=torch.float64, generator=gen)
    eps = torch.tensor([1e-6, 1e-4, 1.0], dtype=torch.float64)
    tab = epi._Tables(x0, x1, gamma, eps)
    A = _design(x0, x1, gamma)
    w = torch.rand(3, 1, 50, dtype=torch.float64, generator=gen)
    torch.testing.assert_close(tab.gram(w), (A * w.mT).mT @ A, rtol=1e-13, atol=1e-13)
    f = torch.randn(3, 9, dtype=torch.float64, generator=gen)
    torch.testing.assert_close(tab.residual(f)[:, 0] * eps.sqrt()[:, None],
                               (A @ f[..., None])[..., 0], rtol=1e-13, atol=1e-13)


class TestSameSolutionAsDense:
    @pytest.mark.parametrize("case", CASES)
    @pytest.mark.parametrize("step", ["inverse", "eigh"])
    def test_plain(self, case, step):
        seed, batch, n, ratio, noise, p, eps = case
        x0, x1 = _points(seed, batch, n, ratio, noise)
        gamma = 0.5 + torch.rand(batch, n, dtype=torch.float64,
                                 generator=torch.Generator().manual_seed(seed))
        A = _design(x0, x1, gamma)
        dense = ihls_solve(A, p, eps, **TIGHT)
        fast = ihls_solve_epipolar(x0, x1, gamma, p, eps, step=step, **TIGHT)
        assert bool(dense.converged.all()) and bool(fast.converged.all())
        assert float((fast.f - dense.f).abs().max()) < 1e-8
        ref = _objective(A, dense.f, p, eps)
        assert float(((_objective(A, fast.f, p, eps) - ref).abs() / ref).max()) < 1e-10
        assert bool((fast.kkt_residual <= 1e-13).all())
        # the inverse step needs about as many iterations as the eigh step
        assert abs(float(fast.iterations.double().mean())
                   - float(dense.iterations.double().mean())) <= 0.1 * float(
            dense.iterations.double().mean()) + 2

    @pytest.mark.parametrize("case", CASES)
    def test_accelerated_lands_on_the_plain_solution(self, case):
        seed, batch, n, ratio, noise, p, eps = case
        x0, x1 = _points(seed, batch, n, ratio, noise)
        plain = ihls_solve(_design(x0, x1), p, eps, **TIGHT)
        fast = ihls_solve_epipolar(x0, x1, None, p, eps, accelerate=True, **TIGHT)
        assert bool(fast.converged.all())
        assert float((fast.f - plain.f).abs().max()) < 1e-6
        assert float(fast.iterations.double().mean()) < 0.6 * float(
            plain.iterations.double().mean())

    def test_default_tolerance_same_accuracy(self):
        x0, x1 = _points(5, 6, 400, 0.3, 1e-3)
        A = _design(x0, x1)
        dense = ihls_solve(A, 0.5, 1e-6)
        fast = ihls_solve_epipolar(x0, x1)
        assert dense.converged.tolist() == fast.converged.tolist()
        ok = dense.converged  # pairs stopped by max_iters are mid-way and not comparable
        assert int(ok.sum()) >= 2
        ref = _objective(A[ok], dense.f[ok], 0.5, 1e-6)
        rel = (_objective(A[ok], fast.f[ok], 0.5, 1e-6) - ref).abs() / ref
        assert float(rel.max()) < 1e-9


@pytest.mark.parametrize("accelerate", [False, True])
def test_objective_never_increases(accelerate):
    """The output with max_iters=k is the k-th iterate (deterministic solve)."""
    x0, x1 = _points(3, 6, 300, 0.4, 1e-3)
    A = _design(x0, x1)
    values = torch.stack([
        _objective(A, ihls_solve_epipolar(x0, x1, None, 0.5, 1e-6, max_iters=k, tol=0.0,
                                          accelerate=accelerate).f, 0.5, 1e-6)
        for k in range(0, 60)
    ])
    increase = (values[1:] - values[:-1]) / values[:-1]
    assert float(increase.max()) <= 1e-13
    assert bool((values[-1] < values[0]).all())


def test_inverse_step_lowers_rayleigh_quotient_and_falls_back():
    gen = torch.Generator().manual_seed(1)
    M = torch.randn(6, 9, 9, dtype=torch.float64, generator=gen)
    gram = M @ M.mT + 1e-3 * torch.eye(9, dtype=torch.float64)
    gram[5] = 0.0  # Cholesky fails: the eigh step is used
    f = torch.nn.functional.normalize(torch.randn(6, 9, dtype=torch.float64, generator=gen), dim=-1)
    kkt, lam, trace = epi._kkt(gram, f)
    f_new = epi._inverse_step(gram, f, lam, trace, torch.zeros_like(kkt))
    assert bool(torch.isfinite(f_new).all())
    torch.testing.assert_close(f_new.norm(dim=-1), torch.ones(6, dtype=torch.float64))
    rq = ((gram @ f_new[..., None])[..., 0] * f_new).sum(-1)
    assert bool((rq[:5] <= lam[:5]).all()) and bool((rq[:5] < lam[:5]).any())
    torch.testing.assert_close(f_new[5], epi._eigh_step(gram[5:], f[5:])[0])
    # far from stationarity (large KKT) every pair takes the eigh step
    f_far = epi._inverse_step(gram, f, lam, trace, torch.ones_like(kkt))
    torch.testing.assert_close(f_far, epi._eigh_step(gram, f))


def test_stationary_non_minimal_eigenvector_is_left():
    """p = 2 from the second eigenvector of A^T A: a KKT point, but not the minimum. The
    fast path detects it and continues to the least-squares solution."""
    x0, x1 = _points(2, 3, 60, 0.2, 1e-2)
    A = _design(x0, x1)
    vecs = torch.linalg.eigh(A.mT @ A)[1]
    res = ihls_solve_epipolar(x0, x1, None, 2.0, 1e-6, f0=vecs[..., 1])
    assert bool(res.converged.all()) and bool((res.iterations == 1).all())
    assert float(((res.f * vecs[..., 0]).sum(-1).abs() - 1).abs().max()) < 1e-10
    # without budget for the extra step the pairs are reported as not converged
    short = ihls_solve_epipolar(x0, x1, None, 2.0, 1e-6, f0=vecs[..., 1], max_iters=0)
    assert not bool(short.converged.any())


@pytest.mark.parametrize("p", [0.5, 1.0])
def test_gradients_equal_dense_path(p):
    x0, x1 = _points(7, 2, 20, 0.2, 1e-2)
    gamma = 0.5 + torch.rand(2, 20, dtype=torch.float64, generator=torch.Generator().manual_seed(2))
    cot = torch.randn(2, 9, dtype=torch.float64, generator=torch.Generator().manual_seed(0))
    grads = []
    for fast in (False, True):
        leaves = [t.clone().requires_grad_(True) for t in (x0, x1, gamma)]
        p_t = torch.tensor(p, dtype=torch.float64, requires_grad=True)
        eps_t = torch.tensor(1e-4, dtype=torch.float64, requires_grad=True)
        if fast:
            out = ihls_solve_epipolar(*leaves, p_t, eps_t, **TIGHT).f
        else:
            out = ihls(_design(*leaves), p_t, eps_t, **TIGHT)
        grads.append(torch.autograd.grad((out * cot).sum(), [*leaves, p_t, eps_t]))
    for name, g_fast, g_dense in zip(("x0", "x1", "weights", "p", "eps"), grads[1], grads[0]):
        rel = float((g_fast - g_dense).norm() / g_dense.norm())
        assert rel < 1e-6, f"d/d{name}: relative difference {rel:.2e}"


def test_float32_in_float32_out():
    x0, x1 = _points(1, 2, 80, 0.2, 1e-3)
    res = ihls_solve_epipolar(x0.float(), x1.float())
    assert res.f.dtype == torch.float32 and res.f.shape == (2, 9)
    torch.testing.assert_close(res.f.double(), ihls_solve_epipolar(x0, x1).f, atol=1e-5, rtol=0)


@pytest.mark.parametrize("case", ["few_rows", "zero_weights"])
def test_degenerate_pair_flagged_not_nan(case):
    x0, x1 = _points(3, 2, 20, 0.2, 1e-2)
    gamma = torch.ones(2, 20, dtype=torch.float64)
    gamma[1, (5 if case == "few_rows" else 0):] = 0.0
    gamma.requires_grad_(True)
    res = ihls_solve_epipolar(x0, x1, gamma, 0.5, 1e-4, **TIGHT)
    assert res.converged.tolist() == [True, False]
    assert res.degenerate.tolist() == [False, True]
    assert bool(torch.isfinite(res.f).all())
    res.f.sum().backward()
    assert bool(torch.isfinite(gamma.grad).all()) and float(gamma.grad[1].abs().max()) == 0.0
    alone = ihls_solve_epipolar(x0[:1], x1[:1], gamma[:1].detach(), 0.5, 1e-4, **TIGHT)
    torch.testing.assert_close(res.f[0], alone.f[0])


class TestBadInput:
    def test_messages_name_the_problem(self):
        x0, x1 = _points(0, 2, 20, 0.0, 1e-3)
        with pytest.raises(ValueError, match=r"x0 must have shape \(B, N, 2\)"):
            ihls_solve_epipolar(x0[..., :1], x1)
        with pytest.raises(ValueError, match="x0 and x1 must have the same shape"):
            ihls_solve_epipolar(x0, x1[:, :10])
        bad = x1.clone()
        bad[0, 3, 1] = float("nan")
        with pytest.raises(ValueError, match="x1 contains non-finite"):
            ihls_solve_epipolar(x0, bad)
        with pytest.raises(ValueError, match=r"weights must have shape \(2, 20\)"):
            ihls_solve_epipolar(x0, x1, torch.ones(2, 19, dtype=torch.float64))
        with pytest.raises(ValueError, match="weights contain non-finite"):
            ihls_solve_epipolar(x0, x1, torch.full((2, 20), float("inf")))
        with pytest.raises(ValueError, match="f0 must have shape"):
            ihls_solve_epipolar(x0, x1, f0=torch.ones(2, 8))
        with pytest.raises(ValueError, match=r"p must lie in \(0, 2\]"):
            ihls_solve_epipolar(x0, x1, p=2.5)
        with pytest.raises(ValueError, match="eps must be > 0"):
            ihls_solve_epipolar(x0, x1, eps=-1.0)
        with pytest.raises(ValueError, match="step must be"):
            ihls_solve_epipolar(x0, x1, step="lu")
        with pytest.raises(ValueError, match="max_iters must be >= 0"):
            ihls_solve_epipolar(x0, x1, max_iters=-1)
