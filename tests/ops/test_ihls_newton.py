"""Tests of the opt-in safeguarded Riemannian Newton tail, ``accelerate="newton"``."""

from __future__ import annotations

import pytest
import torch
from ihls_problems import CASES, TIGHT, batch_problem

from twoview.ops import ihls, ihls_solve
from twoview.ops._ihls_newton import hessian_weights, newton_candidate


def _objective(A: torch.Tensor, f: torch.Tensor, p, eps) -> torch.Tensor:
    r = (A @ f.double()[..., None])[..., 0]
    p = torch.as_tensor(p, dtype=torch.float64).reshape(-1, 1)
    eps = torch.as_tensor(eps, dtype=torch.float64).reshape(-1, 1)
    return ((1.0 + r.square() / eps) ** (p / 2)).sum(-1)


# problems on which accelerate=True (Anderson) ends at another minimum than plain IHLS
# for at least one pair (measured: one pair each), i.e. flat and nonconvex ones
HARD = [
    (3, 6, 300, 0.4, 1e-3, 0.5, 1e-6),
    (11, 12, 300, 0.5, 1e-3, 0.5, 1e-5),
]


class TestNewton:
    @pytest.mark.parametrize("case", CASES + HARD)
    def test_same_minimum_as_plain(self, case):
        seed, batch, n, ratio, noise, p, eps = case
        A, _ = batch_problem(seed, batch=batch, n=n, outlier_ratio=ratio, noise=noise)
        plain = ihls_solve(A, p, eps, **TIGHT)
        fast = ihls_solve(A, p, eps, accelerate="newton", **TIGHT)
        assert bool(plain.converged.all()) and bool(fast.converged.all())
        assert bool((fast.kkt_residual <= TIGHT["tol"]).all())
        # same stationary point: unit vectors equal (both use the same sign convention)
        assert float((fast.f - plain.f).abs().max()) < 1e-6
        ref = _objective(A, plain.f, p, eps)
        assert float(((_objective(A, fast.f, p, eps) - ref).abs() / ref).max()) < 1e-9

    @pytest.mark.parametrize("case", CASES)
    def test_fewer_iterations_than_plain(self, case):
        """Measured ratios of the mean iteration counts: 0.21-0.28."""
        seed, batch, n, ratio, noise, p, eps = case
        A, _ = batch_problem(seed, batch=batch, n=n, outlier_ratio=ratio, noise=noise)
        plain = ihls_solve(A, p, eps, **TIGHT)
        fast = ihls_solve(A, p, eps, accelerate="newton", **TIGHT)
        assert float(fast.iterations.double().mean()) < 0.4 * float(
            plain.iterations.double().mean())
        assert bool((fast.iterations <= plain.iterations).all())

    def test_per_pair_parameters(self):
        """Mixed p and eps take the general (log1p / exp) weight paths."""
        A, _ = batch_problem(2, batch=4, n=200, outlier_ratio=0.2, noise=1e-3)
        p = torch.tensor([0.5, 0.7, 1.0, 0.3], dtype=torch.float64)
        eps = torch.tensor([1e-6, 1e-5, 1e-6, 1e-4], dtype=torch.float64)
        plain = ihls_solve(A, p, eps, **TIGHT)
        fast = ihls_solve(A, p, eps, accelerate="newton", **TIGHT)
        assert bool(plain.converged.all()) and bool(fast.converged.all())
        assert float((fast.f - plain.f).abs().max()) < 1e-6
        assert float(fast.iterations.double().mean()) < 0.5 * float(
            plain.iterations.double().mean())

    # the step-by-step monotone objective check is in test_ihls_accelerate.py, for both
    # accelerations

    def test_newton_steps_are_taken(self):
        """The tail must change the iterates and converge much faster than MM does."""
        A, _ = batch_problem(0, batch=4, n=200, outlier_ratio=0.2, noise=1e-3)
        plain = ihls_solve(A, 0.5, 1e-6, max_iters=60, tol=0.0)
        fast = ihls_solve(A, 0.5, 1e-6, max_iters=60, tol=0.0, accelerate="newton")
        assert float((plain.f - fast.f).abs().max()) > 1e-9
        assert float(fast.kkt_residual.max()) < 1e-3 * float(plain.kkt_residual.min())

    @pytest.mark.parametrize("case", ["few_rows", "zero_weights"])
    def test_degenerate_pair_flagged_and_isolated(self, case):
        A, _ = batch_problem(3, batch=3, n=60, outlier_ratio=0.2, noise=1e-3)
        gamma = torch.ones(3, 60, dtype=torch.float64)
        gamma[1, (5 if case == "few_rows" else 0):] = 0.0
        gamma.requires_grad_(True)
        res = ihls_solve(A * gamma[..., None], 0.5, 1e-6, accelerate="newton", **TIGHT)
        assert res.converged.tolist() == [True, False, True]
        assert res.degenerate.tolist() == [False, True, False]
        assert bool(torch.isfinite(res.f).all()) and bool(torch.isfinite(res.kkt_residual).all())
        res.f.sum().backward()
        assert bool(torch.isfinite(gamma.grad).all())
        assert float(gamma.grad[1].abs().max()) == 0.0
        # the healthy pairs are unaffected by their degenerate neighbour
        alone = ihls_solve(A[[0, 2]], 0.5, 1e-6, accelerate="newton", **TIGHT)
        assert torch.equal(res.f[[0, 2]].detach(), alone.f)
        assert torch.equal(res.iterations[[0, 2]], alone.iterations)

    def test_bad_accelerate_rejected(self):
        A, _ = batch_problem(0, batch=2, n=20, outlier_ratio=0.0, noise=1e-3)
        with pytest.raises(ValueError, match="accelerate"):
            ihls(A, accelerate="newton", backward="unrolled")
        for bad in ("fast", 2, None):
            with pytest.raises(ValueError, match="accelerate must be one of"):
                ihls(A, accelerate=bad)

    def test_anderson_alias(self):
        A, _ = batch_problem(6, batch=3, n=80, outlier_ratio=0.2, noise=1e-3)
        alias = ihls_solve(A, 0.5, 1e-6, max_iters=40, tol=0.0, accelerate="anderson")
        true = ihls_solve(A, 0.5, 1e-6, max_iters=40, tol=0.0, accelerate=True)
        assert torch.equal(alias.f, true.f)


class TestNewtonPieces:
    @pytest.mark.parametrize("p", [0.5, 0.3, 1.0, 2.0])
    def test_hessian_weights_are_the_second_derivative(self, p):
        """h = eps / p * d^2/dr^2 (1 + r^2/eps)^(p/2), by autograd."""
        eps = torch.tensor([1e-6, 1e-3], dtype=torch.float64)
        r = torch.randn(2, 1, 300, dtype=torch.float64,
                        generator=torch.Generator().manual_seed(1)) * torch.logspace(
            -5, 0, 300, dtype=torch.float64)
        p_b = torch.full((2,), p, dtype=torch.float64)
        x = r.clone().requires_grad_(True)
        loss = (1.0 + x.square() / eps[:, None, None]) ** (p / 2)
        (d1,) = torch.autograd.grad(loss.sum(), x, create_graph=True)
        (d2,) = torch.autograd.grad(d1.sum(), x)
        expected = d2 * eps[:, None, None] / p
        # the autograd reference loses relative accuracy where h is tiny (large s)
        torch.testing.assert_close(hessian_weights(r.clone(), p_b, eps), expected,
                                   rtol=1e-8, atol=1e-14)

    def test_newton_step_minimises_a_quadratic_on_the_sphere(self):
        """For p = 2 the objective is f^T A^T A f, H = Gamma, and the Newton step from a
        point near the smallest eigenvector lands on it to second order."""
        A, _ = batch_problem(1, batch=3, n=50, outlier_ratio=0.0, noise=1e-2)
        gram = A.mT @ A
        evals, evecs = torch.linalg.eigh(gram)
        u = evecs[..., 0]
        delta = 1e-3 * evecs[..., 1]
        f = (u + delta) / (u + delta).norm(dim=-1, keepdim=True)
        f_new, ok, step = newton_candidate(gram, gram, f)
        assert bool(ok.all())
        err0 = (f - u).norm(dim=-1)
        err1 = torch.minimum((f_new - u).norm(dim=-1), (f_new + u).norm(dim=-1))
        assert bool((err1 < 10 * err0.square()).all())
        assert bool(((step - err0).abs() < 1e-2 * err0).all())

    def test_indefinite_hessian_is_refused(self):
        """At the largest eigenvector of Gamma (a maximum for p = 2) the tangent Hessian is
        negative definite: the Cholesky test must refuse the step."""
        A, _ = batch_problem(1, batch=2, n=50, outlier_ratio=0.0, noise=1e-2)
        gram = A.mT @ A
        f = torch.linalg.eigh(gram)[1][..., -1]
        _, ok, _ = newton_candidate(gram, gram, f)
        assert not bool(ok.any())
