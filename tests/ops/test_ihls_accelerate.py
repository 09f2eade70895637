"""Tests of the opt-in safeguarded Anderson acceleration and the fast weight kernels."""

from __future__ import annotations

import pytest
import torch
from ihls_problems import CASES, TIGHT, batch_problem

from twoview.ops import ihls, ihls_solve, robust_weights
from twoview.ops._ihls_forward import _Weights


def _objective(A: torch.Tensor, f: torch.Tensor, p: float, eps: float) -> torch.Tensor:
    r = (A @ f.double()[..., None])[..., 0]
    return ((r.square() + eps) ** (p / 2)).sum(-1)


class TestAccelerated:
    @pytest.mark.parametrize("case", CASES)
    def test_same_solution_as_plain_and_fewer_iterations(self, case):
        seed, batch, n, ratio, noise, p, eps = case
        A, _ = batch_problem(seed, batch=batch, n=n, outlier_ratio=ratio, noise=noise)
        plain = ihls_solve(A, p, eps, **TIGHT)
        fast = ihls_solve(A, p, eps, accelerate=True, **TIGHT)
        assert bool(plain.converged.all()) and bool(fast.converged.all())
        ref = _objective(A, plain.f, p, eps)
        rel = (_objective(A, fast.f, p, eps) - ref).abs() / ref
        assert float(rel.max()) < 1e-9
        # same stationary point: unit vectors equal (both use the same sign convention)
        assert float((fast.f - plain.f).abs().max()) < 1e-6
        assert float(fast.iterations.double().mean()) < 0.6 * float(
            plain.iterations.double().mean())

    @pytest.mark.parametrize("p", [0.5, 0.7])
    @pytest.mark.parametrize("method", [True, "newton"])
    def test_objective_never_increases(self, p, method):
        """The iterate after k steps is the output with max_iters=k (the solve is
        deterministic), so the safeguard is checked step by step (Anderson and Newton)."""
        A, _ = batch_problem(3, batch=6, n=300, outlier_ratio=0.4, noise=1e-3)
        eps = 1e-6
        values = torch.stack([
            _objective(A, ihls(A, p, eps, max_iters=k, tol=0.0, accelerate=method), p, eps)
            for k in range(0, 80)
        ])
        increase = (values[1:] - values[:-1]) / values[:-1]
        assert float(increase.max()) <= 1e-13
        assert bool((values[-1] < values[0]).all())

    def test_extrapolation_is_used_and_accepted(self):
        """Acceleration must change the iterates (not only pass the safeguard)."""
        A, _ = batch_problem(0, batch=4, n=200, outlier_ratio=0.2, noise=1e-3)
        plain = ihls(A, 0.5, 1e-6, max_iters=60, tol=0.0)
        fast = ihls(A, 0.5, 1e-6, max_iters=60, tol=0.0, accelerate=True)
        assert float((plain - fast).abs().max()) > 1e-9

    @pytest.mark.parametrize(("method", "rtol"), [(True, 1e-8), ("newton", 1e-6)])
    def test_gradients_match_plain(self, method, rtol):
        """The implicit backward only sees f*, so equal solutions give equal gradients.

        (A finite-difference gradcheck of the accelerated solve itself is not meaningful:
        its 1e-11-level stopping error is not smooth in A, unlike the plain iteration's.)
        """
        A, _ = batch_problem(7, batch=2, n=14, outlier_ratio=0.2, noise=1e-2)
        weights = torch.randn(2, 9, dtype=torch.float64, generator=torch.Generator().manual_seed(0))
        grads = []
        for accelerate in (False, method):
            leaves = [A.clone().requires_grad_(True),
                      torch.tensor(0.5, dtype=torch.float64, requires_grad=True),
                      torch.tensor(1e-4, dtype=torch.float64, requires_grad=True)]
            out = ihls(*leaves, accelerate=accelerate, **TIGHT)
            grads.append(torch.autograd.grad((out * weights).sum(), leaves))
        for fast, plain in zip(grads[1], grads[0]):
            assert float((fast - plain).norm() / plain.norm()) < rtol

    def test_unrolled_rejected(self):
        A, _ = batch_problem(0, batch=2, n=20, outlier_ratio=0.0, noise=1e-3)
        with pytest.raises(ValueError, match="accelerate"):
            ihls(A, accelerate=True, backward="unrolled")

    def test_default_is_plain(self):
        A, _ = batch_problem(6, batch=3, n=80, outlier_ratio=0.2, noise=1e-3)
        default = ihls_solve(A, 0.5, 1e-6, max_iters=40, tol=0.0)
        plain = ihls_solve(A, 0.5, 1e-6, max_iters=40, tol=0.0, accelerate=False)
        assert torch.equal(default.f, plain.f)


class TestFastWeights:
    @pytest.mark.parametrize("p", [0.5, 1.0, 2.0, 0.3, 1.7])
    def test_weights_and_objective_match_reference(self, p):
        gen = torch.Generator().manual_seed(0)
        r = torch.randn(3, 2, 500, dtype=torch.float64, generator=gen) * torch.logspace(
            -6, 1, 500, dtype=torch.float64)
        p_b = torch.full((3,), p, dtype=torch.float64)
        eps_b = torch.tensor([1e-6, 1e-4, 1e-2], dtype=torch.float64)
        weigh = _Weights(p_b, eps_b)
        assert (weigh.special is not None) == (p in (0.5, 1.0, 2.0))
        ref_w = robust_weights(r.reshape(3, -1), p_b, eps_b).reshape(r.shape)
        ref_obj = ((1 + r.square() / eps_b[:, None, None]) ** (p / 2)).sum(-1)
        w, obj = weigh(r.clone(), objective=True)
        torch.testing.assert_close(w, ref_w, rtol=1e-14, atol=0)
        torch.testing.assert_close(obj, ref_obj, rtol=1e-13, atol=0)
        state = r.clone()
        torch.testing.assert_close(weigh.objective(state), ref_obj, rtol=1e-13, atol=0)
        torch.testing.assert_close(weigh.chosen_weights(state[:, 1:]), ref_w[:, 1:],
                                   rtol=1e-14, atol=0)

    def test_mixed_p_uses_general_form(self):
        weigh = _Weights(torch.tensor([0.5, 1.0], dtype=torch.float64),
                         torch.tensor([1e-6, 1e-6], dtype=torch.float64))
        assert weigh.special is None
