"""Implicit-function-theorem backward of IHLS (see :mod:`twoview.ops.ihls`).

The formulas (w~, phi') are those of :mod:`twoview.ops._ihls_robust`.

With the scaled weights w~(r) = (1 + r^2/eps)^((p-2)/2) the stationarity condition is

    g(f, theta) = (I - f f^T) h(f, theta) = 0,   h = A^T (w~(A f) * A f).

Its Jacobian in f, restricted to the tangent space of the sphere at f*, is the symmetric
Riemannian Hessian  J = P (H - lambda I) P  with P = I - f f^T, H = A^T diag(phi'(r)) A,
phi(r) = w~(r) r and lambda = f^T h. The backward solves J v = P dL/df on the tangent
space (f f^T is added to make the gauge direction invertible) and returns -v^T dg/dtheta.
"""

from __future__ import annotations

import torch
from torch import Tensor

from twoview.ops._ihls_robust import project_tangent, robust_weights, weight_and_slope

# Relative damping of the tangent solve, and the condition number above which the
# damped solve is replaced by a pseudo-inverse (minimum-norm least squares).
_DAMPING = 1e-12
_MAX_COND = 1e10
_PINV_RTOL = 1e-10


def stationarity(A: Tensor, p: Tensor, eps: Tensor, f: Tensor) -> Tensor:
    """KKT residual g = (I - f f^T) A^T (w~(A f) * A f) = (I - f f^T) Gamma(f) f, (B, d).

    Args:
        A: (B, N, d). p, eps: (B,). f: (B, d) unit vectors.
    """
    residual = torch.einsum("bnd,bd->bn", A, f)
    h = torch.einsum("bnd,bn->bd", A, robust_weights(residual, p, eps) * residual)
    return project_tangent(h, f)


def tangent_hessian(A: Tensor, p: Tensor, eps: Tensor, f: Tensor) -> Tensor:
    """J = P (H - lambda I) P, the Jacobian of g in f on the tangent space, (B, d, d)."""
    residual = torch.einsum("bnd,bd->bn", A, f)
    weights, dphi = weight_and_slope(residual, p, eps)
    hess = (A * dphi[..., None]).mT @ A
    lam = (torch.einsum("bnd,bn->bd", A, weights * residual) * f).sum(-1)
    eye = torch.eye(f.shape[-1], dtype=f.dtype, device=f.device)
    proj = eye - f[:, :, None] * f[:, None, :]
    jac = proj @ (hess - lam[:, None, None] * eye) @ proj
    return 0.5 * (jac + jac.mT)


def solve_tangent(jac: Tensor, f: Tensor, rhs: Tensor) -> tuple[Tensor, Tensor]:
    """Solve J v = rhs for v orthogonal to f; returns (v (B, d), ill_conditioned (B,)).

    ``rhs`` must already lie in the tangent space. The gauge direction f is made
    invertible by adding scale * f f^T, which leaves the tangent solution unchanged.
    """
    dim = f.shape[-1]
    scale = torch.diagonal(jac, dim1=-2, dim2=-1).abs().sum(-1) / dim
    scale = scale.clamp_min(torch.finfo(jac.dtype).tiny)
    eye = torch.eye(dim, dtype=jac.dtype, device=jac.device)
    system = jac + scale[:, None, None] * (f[:, :, None] * f[:, None, :] + _DAMPING * eye)
    evals = torch.linalg.eigvalsh(system).abs()
    ill = evals.max(-1).values > _MAX_COND * evals.min(-1).values
    v = torch.linalg.solve(system, rhs[..., None])[..., 0]
    if bool(ill.any()):
        pinv = torch.linalg.pinv(system[ill], rtol=_PINV_RTOL, hermitian=True)
        v = v.clone()
        v[ill] = (pinv @ rhs[ill][..., None])[..., 0]
    return v, ill


def implicit_vjp(
    A: Tensor,
    p: Tensor,
    eps: Tensor,
    f_star: Tensor,
    grad_f: Tensor,
    degenerate: Tensor,
    need: tuple[bool, bool, bool],
) -> tuple[Tensor | None, Tensor | None, Tensor | None]:
    """Gradients of L with respect to (A, p, eps) given dL/df at the solution.

    Args:
        A: (B, N, d) float64. p, eps: (B,) float64. f_star: (B, d) float64 unit vectors.
        grad_f: (B, d) incoming gradient. degenerate: (B,) pairs that get zero gradient.
        need: which of (A, p, eps) need a gradient.

    Returns:
        (grad_A (B, N, d) | None, grad_p (B,) | None, grad_eps (B,) | None).
    """
    f = f_star.detach()
    rhs = project_tangent(grad_f, f)
    jac = tangent_hessian(A, p, eps, f)
    v, _ = solve_tangent(jac, f, rhs)
    bad = degenerate | ~torch.isfinite(v).all(-1)
    v = torch.where(bad[:, None], torch.zeros_like(v), v)

    with torch.enable_grad():
        leaves = [x.detach().requires_grad_(flag) for x, flag in zip((A, p, eps), need)]
        g = stationarity(leaves[0], leaves[1], leaves[2], f)
        wanted = [x for x, flag in zip(leaves, need) if flag]
        grads = iter(torch.autograd.grad(g, wanted, grad_outputs=-v, allow_unused=True))
    return tuple(next(grads) if flag else None for flag in need)


class ImplicitIHLS(torch.autograd.Function):
    """Attaches the implicit-function-theorem gradient to a converged solution.

    ``ImplicitIHLS.apply(A, p, eps, f_star, degenerate)``: forward is the identity on the
    (already computed) float64 solution (B, d); only A (B, N, d), p, eps (B,) and f* are
    saved, so memory does not depend on the number of forward iterations.
    """

    @staticmethod
    def forward(ctx, A: Tensor, p: Tensor, eps: Tensor, f_star: Tensor,
                degenerate: Tensor) -> Tensor:
        ctx.save_for_backward(A, p, eps, f_star, degenerate)
        ctx.input_dtypes = (A.dtype, p.dtype, eps.dtype)
        return f_star.clone()

    @staticmethod
    def backward(ctx, grad_f: Tensor):
        A, p, eps, f_star, degenerate = ctx.saved_tensors
        grad_A, grad_p, grad_eps = implicit_vjp(
            A.double(), p.double(), eps.double(), f_star, grad_f.double(), degenerate,
            need=ctx.needs_input_grad[:3],
        )
        a_dtype, p_dtype, eps_dtype = ctx.input_dtypes
        return (
            None if grad_A is None else grad_A.to(a_dtype),
            None if grad_p is None else grad_p.to(p_dtype),
            None if grad_eps is None else grad_eps.to(eps_dtype),
            None,
            None,
        )
