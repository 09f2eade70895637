"""Truncated unrolling (``backward="unrolled", unroll_depth=K``): the forward is the solve's,
the gradient is the K-step truncation of the implicit one, tending to it as K grows, and the
memory grows with K, not with the solve's iterations."""

from __future__ import annotations

import pytest
import torch
from ihls_problems import CONVERGED, batch_problem
from torch.autograd.graph import saved_tensors_hooks

from twoview.errors import UsageError
from twoview.models import IHLSSolver
from twoview.ops import ihls, ihls_solve


def _problem() -> torch.Tensor:
    A, _ = batch_problem(seed=11, batch=2, n=20, outlier_ratio=0.2, noise=1e-2)
    assert bool(ihls_solve(A, 0.5, 1e-4, **CONVERGED).converged.all())
    return A


def _grads(A: torch.Tensor, **kw) -> tuple[torch.Tensor, torch.Tensor]:
    """d/dA and d/dp of a fixed random linear function of the converged solution."""
    weights = torch.randn(2, 9, dtype=torch.float64, generator=torch.Generator().manual_seed(0))
    leaf = A.clone().requires_grad_(True)
    p = torch.tensor(0.5, dtype=torch.float64, requires_grad=True)
    out = (ihls(leaf, p, 1e-4, **(CONVERGED | kw)) * weights).sum()
    return torch.autograd.grad(out, (leaf, p))


def _rel(g: torch.Tensor, ref: torch.Tensor) -> float:
    return float((g - ref).norm() / ref.norm())


def test_forward_and_diagnostics_are_the_solves() -> None:
    A = _problem()
    full = ihls_solve(A, 0.5, 1e-4, **CONVERGED)
    for depth in (1, 5):
        cut = ihls_solve(A.requires_grad_(True), 0.5, 1e-4, backward="unrolled",
                         unroll_depth=depth, **CONVERGED)
        assert cut.f.requires_grad
        torch.testing.assert_close(cut.f.detach(), full.f, atol=1e-10, rtol=0)
        assert torch.equal(cut.iterations, full.iterations)
        assert torch.equal(cut.converged, full.converged)


def test_gradient_tends_to_the_implicit_one() -> None:
    """The truncation error falls with K; deep enough it is the implicit gradient (which the
    gradcheck of test_ihls.py verifies against finite differences)."""
    A = _problem()
    g_A, g_p = _grads(A, backward="implicit")
    errors = {}
    for depth in (1, 5, 20, 100):
        t_A, t_p = _grads(A, backward="unrolled", unroll_depth=depth)
        errors[depth] = (_rel(t_A, g_A), _rel(t_p, g_p))
    assert errors[1][0] > 0.1  # a shallow cut is a different gradient ...
    assert errors[1][0] > errors[5][0] > errors[20][0] > errors[100][0]
    assert max(errors[100]) < 1e-8  # ... a deep one the implicit gradient


def _saved_bytes(max_iters: int, depth: int) -> int:
    A, _ = batch_problem(8, batch=4, n=200, outlier_ratio=0.2, noise=1e-3)
    A = A.requires_grad_(True)
    total = 0

    def pack(t: torch.Tensor) -> torch.Tensor:
        nonlocal total
        total += t.numel() * t.element_size()
        return t

    with saved_tensors_hooks(pack, lambda t: t):
        ihls(A, 0.5, 1e-6, max_iters=max_iters, tol=0.0, backward="unrolled",
             unroll_depth=depth)
    return total


def test_memory_grows_with_the_depth_not_the_iterations() -> None:
    assert _saved_bytes(10, 3) == _saved_bytes(100, 3) > 0
    assert _saved_bytes(10, 12) > 3 * _saved_bytes(10, 3)


@pytest.mark.parametrize("kw, match", [
    ({"backward": "implicit", "unroll_depth": 5}, "needs backward='unrolled'"),
    ({"backward": "unrolled", "unroll_depth": 0}, "positive integer"),
    ({"backward": "unrolled", "unroll_depth": 2.5}, "positive integer"),
])
def test_bad_depth(kw: dict, match: str) -> None:
    A = _problem()
    with pytest.raises(ValueError, match=match):
        ihls(A, 0.5, 1e-4, **kw)
    with pytest.raises(UsageError, match=match):
        IHLSSolver(**kw)


def test_solver_passes_the_depth_on() -> None:
    A = _problem().requires_grad_(True)
    solver = IHLSSolver(eps=1e-4, max_iters=5000, tol=1e-14, backward="unrolled",
                        unroll_depth=3)
    assert "unroll_depth=3" in repr(solver)
    f = solver(A).f
    ref = ihls(A, 0.5, 1e-4, backward="unrolled", unroll_depth=3, **CONVERGED)
    g, g_ref = (torch.autograd.grad(x[:, 0].sum(), A)[0] for x in (f, ref))
    torch.testing.assert_close(g, g_ref)


def test_no_extra_steps_without_autograd() -> None:
    A = _problem()
    full = ihls_solve(A, 0.5, 1e-4, **CONVERGED).f
    with torch.no_grad():
        cut = ihls_solve(A.clone().requires_grad_(True), 0.5, 1e-4, backward="unrolled",
                         unroll_depth=5, **CONVERGED).f
    assert torch.equal(cut, full) and not cut.requires_grad
