"""Tests of twoview.ops.ihls: forward correctness, gradients, memory and bad input."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from ihls_problems import CONVERGED, batch_problem, inlier_sampson
from torch.autograd.graph import saved_tensors_hooks

from twoview.ops import IHLSResult, ihls, ihls_solve


def _converged_problem(p: float, eps: float = 1e-4, seed: int = 3, n: int = 20):
    A, problems = batch_problem(seed=seed, batch=2, n=n, outlier_ratio=0.2, noise=1e-2)
    res = ihls_solve(A, p, eps, **CONVERGED)
    assert bool(res.converged.all()), "test problem must converge"
    return A, problems


class TestForward:
    def test_shapes_dtype_unit_norm(self):
        A, _ = batch_problem(0, batch=3, n=50, outlier_ratio=0.2, noise=1e-3)
        res = ihls_solve(A.float(), 0.5, 1e-6)
        assert isinstance(res, IHLSResult)
        assert res.f.shape == (3, 9) and res.f.dtype == torch.float32
        assert res.iterations.shape == res.converged.shape == res.kkt_residual.shape == (3,)
        torch.testing.assert_close(res.f.norm(dim=-1), torch.ones(3), atol=1e-6, rtol=0)

    def test_float32_matches_float64(self):
        A, _ = batch_problem(1, batch=2, n=60, outlier_ratio=0.2, noise=1e-3)
        f64 = ihls(A, 0.5, 1e-6)
        f32 = ihls(A.float(), 0.5, 1e-6)
        torch.testing.assert_close(f32.double(), f64, atol=1e-5, rtol=0)

    def test_p2_is_least_squares_eigenvector(self):
        A, _ = batch_problem(2, batch=4, n=30, outlier_ratio=0.3, noise=1e-2)
        f = ihls(A, 2.0, 1e-6)
        for b in range(4):
            _, vecs = np.linalg.eigh(A[b].numpy().T @ A[b].numpy())
            u = vecs[:, 0]
            assert abs(abs(float(u @ f[b].numpy())) - 1.0) < 1e-12

    def test_sign_convention_largest_entry_positive(self):
        A, _ = batch_problem(4, batch=5, n=40, outlier_ratio=0.1, noise=1e-3)
        f = ihls(A, 0.5, 1e-6)
        idx = f.abs().argmax(-1)
        assert bool((f.gather(-1, idx[:, None]) > 0).all())
        f_neg = ihls(A, 0.5, 1e-6, f0=-f)
        torch.testing.assert_close(f_neg, f, atol=1e-8, rtol=0)

    def test_robust_to_40_percent_gross_outliers(self):
        """At the noise level with a RANSAC-like start, where least squares is far off."""
        noise = 1e-3
        A, problems = batch_problem(5, batch=8, n=400, outlier_ratio=0.4, noise=noise)
        rng = np.random.default_rng(0)
        starts = []
        for pr in problems:  # a hypothesis fitted to 12 clean matches, as a sampler gives
            clean = np.flatnonzero(pr["inlier"])[:12]
            rows = A[len(starts), clean].numpy()
            starts.append(np.linalg.eigh(rows.T @ rows)[1][:, 0] + 0.02 * rng.normal(size=9))
        res = ihls_solve(A, 0.5, 1e-6, torch.from_numpy(np.stack(starts)), max_iters=300)
        ls = ihls(A, 0.5, 1e-6, max_iters=0)
        robust = [inlier_sampson(pr, res.f[i].numpy()) for i, pr in enumerate(problems)]
        plain = [inlier_sampson(pr, ls[i].numpy()) for i, pr in enumerate(problems)]
        truth = [inlier_sampson(pr, pr["E_n"]) for pr in problems]
        assert bool(res.converged.all())
        assert max(robust) < 1.5 * max(truth) < 1.5 * noise
        assert min(plain) > 10 * noise

    def test_generic_dimension_line_fit(self):
        """d=3: fit a 2-D line a x + b y + c = 0 through points with 30% outliers."""
        rng = np.random.default_rng(7)
        normal = np.array([0.6, 0.8, -0.3])
        s = rng.uniform(-2, 2, 200)
        pts = np.c_[-0.8 * s, 0.6 * s] + 0.3 * normal[:2]  # on the line
        pts += 1e-3 * rng.normal(size=pts.shape)
        pts[:60] = rng.uniform(-2, 2, (60, 2))
        A = torch.from_numpy(np.c_[pts, np.ones(200)])[None]
        f0 = torch.from_numpy(normal + 0.05 * rng.normal(size=3))[None]
        f = ihls(A, 0.5, 1e-8, f0=f0, max_iters=200)[0].numpy()
        truth = normal / np.linalg.norm(normal)
        assert abs(abs(f @ truth) - 1) < 1e-6

    def test_iterations_and_converged_reported(self):
        A, _ = batch_problem(6, batch=3, n=80, outlier_ratio=0.2, noise=1e-3)
        full = ihls_solve(A, 0.5, 1e-6, max_iters=500, tol=1e-10)
        assert bool(full.converged.all()) and bool((full.kkt_residual <= 1e-10).all())
        assert bool((full.iterations > 0).all())
        short = ihls_solve(A, 0.5, 1e-6, max_iters=1, tol=1e-14)
        assert not bool(short.converged.any()) and bool((short.iterations == 1).all())


def _make_fn(mode: str, weights: torch.Tensor, **kw):
    def fn(A, p, eps):
        return (ihls(A, p, eps, backward=mode, **(CONVERGED | kw)) * weights).sum()
    return fn


class TestGradients:
    @pytest.mark.parametrize("p", [0.25, 0.5, 1.0])
    def test_gradcheck(self, p):
        A, _ = _converged_problem(p, seed=7, n=14)
        A = A.clone().requires_grad_(True)
        p_t = torch.full((2,), p, dtype=torch.float64, requires_grad=True)
        eps = torch.tensor(1e-4, dtype=torch.float64, requires_grad=True)
        assert torch.autograd.gradcheck(
            lambda A_, p_, e_: ihls(A_, p_, e_, **CONVERGED), (A, p_t, eps),
            eps=1e-7, atol=1e-6, rtol=1e-4,
        )

    @pytest.mark.parametrize("p", [0.5, 1.0])
    def test_three_way_agreement(self, p):
        """Implicit vs unrolled (at convergence) vs central differences of the solve."""
        A, _ = _converged_problem(p, seed=11)
        weights = torch.randn(2, 9, dtype=torch.float64, generator=torch.Generator().manual_seed(0))
        p_t = torch.tensor(p, dtype=torch.float64)
        eps = torch.tensor(1e-4, dtype=torch.float64)
        grads = {}
        for mode in ("implicit", "unrolled"):
            leaves = [x.clone().requires_grad_(True) for x in (A, p_t, eps)]
            out = _make_fn(mode, weights)(*leaves)
            grads[mode] = torch.autograd.grad(out, leaves)
        fn = _make_fn("implicit", weights)
        # directional central differences of the full solve, along random directions in A
        directions = torch.randn((12, *A.shape), dtype=torch.float64,
                                 generator=torch.Generator().manual_seed(1))
        h = 1e-6
        with torch.no_grad():
            fd_A = torch.stack([(fn(A + h * d, p_t, eps) - fn(A - h * d, p_t, eps)) / (2 * h)
                                for d in directions])
            fd_p = (fn(A, p_t + h, eps) - fn(A, p_t - h, eps)) / (2 * h)
            he = 1e-9
            fd_eps = (fn(A, p_t, eps + he) - fn(A, p_t, eps - he)) / (2 * he)
        for mode, (g_A, g_p, g_eps) in grads.items():
            dir_A = (directions * g_A).sum(dim=(1, 2, 3))
            for name, g, ref in (("A", dir_A, fd_A), ("p", g_p, fd_p), ("eps", g_eps, fd_eps)):
                rel = float((g - ref).norm() / ref.norm())
                assert rel < 1e-4, f"{mode} d/d{name}: relative error {rel:.2e}"
        for g_imp, g_unr in zip(grads["implicit"], grads["unrolled"]):
            assert float((g_imp - g_unr).norm() / g_unr.norm()) < 1e-4

    def test_float32_input_gets_float32_gradient(self):
        A, _ = _converged_problem(0.5)
        A32 = A.float().requires_grad_(True)
        ihls(A32, 0.5, 1e-4).sum().backward()
        assert A32.grad.dtype == torch.float32 and bool(torch.isfinite(A32.grad).all())

    def test_gradient_flows_to_row_weights(self):
        """Weights gamma scale rows (A = diag(gamma) A0): d f / d gamma is non-zero."""
        A, _ = _converged_problem(0.5)
        gamma = torch.rand(2, 20, dtype=torch.float64, requires_grad=True)
        f = ihls(A * gamma[..., None], 0.5, 1e-4)
        f[:, 0].sum().backward()
        assert bool(torch.isfinite(gamma.grad).all()) and float(gamma.grad.abs().max()) > 0


def _saved_bytes(mode: str, max_iters: int) -> int:
    A, _ = batch_problem(8, batch=4, n=200, outlier_ratio=0.2, noise=1e-3)
    A = A.requires_grad_(True)
    total = 0

    def pack(t):
        nonlocal total
        total += t.numel() * t.element_size()
        return t

    with saved_tensors_hooks(pack, lambda t: t):
        ihls(A, 0.5, 1e-6, max_iters=max_iters, tol=0.0, backward=mode)
    return total


class TestMemory:
    def test_implicit_saved_bytes_independent_of_iterations(self):
        few, many = _saved_bytes("implicit", 10), _saved_bytes("implicit", 100)
        assert few == many > 0

    def test_unrolled_saved_bytes_grow_with_iterations(self):
        assert _saved_bytes("unrolled", 100) > 5 * _saved_bytes("unrolled", 10)


class TestBadInput:
    def test_non_finite_A(self):
        A, _ = batch_problem(0, batch=2, n=20, outlier_ratio=0.0, noise=1e-3)
        A[1, 3, 2] = float("nan")
        with pytest.raises(ValueError, match="non-finite"):
            ihls(A)

    @pytest.mark.parametrize("shape", [(20, 9), (1, 2, 20, 9)])
    def test_wrong_rank(self, shape):
        with pytest.raises(ValueError, match=r"A must have shape \(B, N, d\)"):
            ihls(torch.randn(shape, dtype=torch.float64))

    def test_mismatched_f0_and_params(self):
        A = torch.randn(2, 20, 9, dtype=torch.float64)
        with pytest.raises(ValueError, match="f0 must have shape"):
            ihls(A, f0=torch.randn(2, 8, dtype=torch.float64))
        with pytest.raises(ValueError, match="p must be a float or have shape"):
            ihls(A, p=torch.tensor([0.5, 0.5, 0.5]))
        with pytest.raises(ValueError, match=r"p must lie in \(0, 2\]"):
            ihls(A, p=3.0)
        with pytest.raises(ValueError, match="eps must be > 0"):
            ihls(A, eps=0.0)
        with pytest.raises(ValueError, match="backward must be"):
            ihls(A, backward="bptt")

    @pytest.mark.parametrize("case", ["few_rows", "zero_weights"])
    def test_degenerate_pair_flagged_and_isolated(self, case):
        A, _ = _converged_problem(0.5)
        gamma = torch.ones(2, 20, dtype=torch.float64)
        gamma[1, (5 if case == "few_rows" else 0):] = 0.0
        gamma.requires_grad_(True)
        res = ihls_solve(A * gamma[..., None], 0.5, 1e-4, **CONVERGED)
        assert res.converged.tolist() == [True, False]
        assert res.degenerate.tolist() == [False, True]
        assert bool(torch.isfinite(res.f).all())
        res.f.sum().backward()
        assert bool(torch.isfinite(gamma.grad).all())
        assert float(gamma.grad[1].abs().max()) == 0.0
        # the healthy pair is unaffected by its degenerate neighbour
        alone = A[:1].clone().requires_grad_(True)
        ihls(alone, 0.5, 1e-4, **CONVERGED).sum().backward()
        torch.testing.assert_close(res.f[0], ihls(A[:1], 0.5, 1e-4, **CONVERGED)[0])
        expected = (alone.grad[0] * A[0]).sum(-1)  # chain rule through the row scaling
        torch.testing.assert_close(gamma.grad[0], expected, rtol=1e-8, atol=1e-10)
