"""Batched 3x3 / small symmetric linear algebra with gradients that survive degenerate spectra.

The spectral decompositions below run in float64 under custom autograd Functions whose
backward passes only divide by the spectral gaps the output actually depends on:

* :func:`project_rank2` (nearest rank-2 matrix) needs only sigma_i^2 - sigma_3^2, i = 1, 2,
  so it stays finite when sigma_1 = sigma_2 (every essential matrix).
* ``_smallest_eigenvector`` needs only lambda_i - lambda_min.
* ``_polar_so3`` (nearest rotation) needs only sigma_i + sigma_j.

Plain ``torch.linalg.svd`` / ``eigh`` backward forms 1 / (sigma_i^2 - sigma_j^2) for every
pair and returns NaN (0 / 0) or inf on any repeated value, even when the output does not
depend on the degenerate subspace.
"""

from __future__ import annotations

from collections.abc import Sequence

import torch
from torch import Tensor
from torch.autograd.function import FunctionCtx, once_differentiable

# Relative floor for the spectral gaps in the backward passes: the true derivative diverges
# as a gap closes, the clamp caps it at ~1 / _GAP_RTOL instead of producing inf / NaN.
_GAP_RTOL = 1e-12
_TINY = torch.finfo(torch.float64).tiny


def _check_shapes(*items: tuple[str, Tensor, Sequence[int | str]]) -> dict[str, int]:
    """Check ``(name, tensor, expected)`` triples; string dims must agree across items.

    Raises:
        TypeError: when an item is not a tensor.
        ValueError: naming the first argument whose shape does not match.
    """
    sizes: dict[str, int] = {}
    for name, x, expected in items:
        if not isinstance(x, Tensor):
            raise TypeError(f"{name}: expected a torch.Tensor, got {type(x).__name__}")
        ok = x.ndim == len(expected)
        if ok:
            for dim, e in zip(x.shape, expected, strict=True):
                if isinstance(e, str):
                    if sizes.setdefault(e, dim) != dim:
                        ok = False
                elif dim != e:
                    ok = False
        if not ok:
            want = ", ".join(
                f"{e}={sizes[e]}" if isinstance(e, str) and e in sizes else str(e) for e in expected
            )
            raise ValueError(f"{name}: expected shape ({want}), got {tuple(x.shape)}")
    return sizes


def _check_float(*items: tuple[str, Tensor]) -> torch.dtype:
    """Raise TypeError on non-floating tensors; return the promoted dtype of all items."""
    dtype = None
    for name, x in items:
        if not x.is_floating_point():
            raise TypeError(f"{name}: expected a floating-point tensor, got {x.dtype}")
        dtype = x.dtype if dtype is None else torch.promote_types(dtype, x.dtype)
    assert dtype is not None
    return dtype


def _safe_norm(x: Tensor, dim: int | tuple[int, ...] = -1, eps: float = 1e-30) -> Tensor:
    """Euclidean norm with value and gradient finite at zero (norm floored at ``eps``)."""
    return (x * x).sum(dim=dim).clamp_min(eps * eps).sqrt()


def _skew(v: Tensor) -> Tensor:
    """[v]_x for any leading shape: (..., 3) -> (..., 3, 3), unchecked."""
    x, y, z = v.unbind(-1)
    o = torch.zeros_like(x)
    return torch.stack([o, -z, y, z, o, -x, -y, x, o], dim=-1).unflatten(-1, (3, 3))


def skew(v: Tensor) -> Tensor:
    """Cross-product matrix, ``skew(v) @ w == cross(v, w)``.

    Args:
        v: (B, 3) vectors.

    Returns:
        (B, 3, 3) skew-symmetric matrices [v]_x, dtype of ``v``.
    """
    _check_shapes(("v", v, ("B", 3)))
    _check_float(("v", v))
    return _skew(v)


def _cofactor(m: Tensor) -> Tensor:
    """Cofactor matrix of (..., 3, 3); row i is the cross product of the other two rows."""
    r0, r1, r2 = m.unbind(-2)
    return torch.stack(
        [torch.linalg.cross(r1, r2), torch.linalg.cross(r2, r0), torch.linalg.cross(r0, r1)],
        dim=-2,
    )


class _ProjectRank2Fn(torch.autograd.Function):
    """P = U diag(s1, s2, 0) V^T on float64 (B, 3, 3) input.

    With C = U^T dF V, dP = U (C - M(C)) V^T where M is zero except, for i in {1, 2},
        M_33 = C_33,
        M_i3 = s3 (s3 C_i3 + s_i C_3i) / (s3^2 - s_i^2),
        M_3i = s3 (s_i C_i3 + s3 C_3i) / (s3^2 - s_i^2).
    The map C -> M(C) is self-adjoint, so the VJP has the same form applied to U^T G V.
    """

    @staticmethod
    def forward(ctx: FunctionCtx, F: Tensor) -> Tensor:
        U, S, Vh = torch.linalg.svd(F)
        ctx.save_for_backward(U, S, Vh)
        return (U[..., :2] * S[..., None, :2]) @ Vh[..., :2, :]

    @staticmethod
    @once_differentiable
    def backward(ctx: FunctionCtx, G: Tensor) -> Tensor:
        U, S, Vh = ctx.saved_tensors
        Gh = U.mT @ G @ Vh.mT
        s3 = S[..., 2]
        floor = _GAP_RTOL * S[..., 0].square() + _TINY
        M = torch.zeros_like(Gh)
        M[..., 2, 2] = Gh[..., 2, 2]
        for i in range(2):
            gap = (S[..., i].square() - s3.square()).clamp_min(floor)
            gi3, g3i = Gh[..., i, 2], Gh[..., 2, i]
            M[..., i, 2] = -s3 * (s3 * gi3 + S[..., i] * g3i) / gap
            M[..., 2, i] = -s3 * (S[..., i] * gi3 + s3 * g3i) / gap
        return U @ (Gh - M) @ Vh


def project_rank2(F: Tensor) -> Tensor:
    """Nearest rank-2 matrix in Frobenius norm (smallest singular value set to zero).

    Computed in float64. The gradient divides only by sigma_i^2 - sigma_3^2 (i = 1, 2), so it
    is exact and finite when the two largest singular values coincide. Where sigma_2 =
    sigma_3 the projection is not differentiable; the gap is floored and the gradient
    stays finite. Not twice differentiable.

    Args:
        F: (B, 3, 3) matrices.

    Returns:
        (B, 3, 3) rank-<=2 matrices, dtype of ``F``.
    """
    _check_shapes(("F", F, ("B", 3, 3)))
    dtype = _check_float(("F", F))
    return _ProjectRank2Fn.apply(F.to(torch.float64)).to(dtype)


class _SmallestEigvecFn(torch.autograd.Function):
    """Unit eigenvector of the smallest eigenvalue of symmetric float64 (..., n, n).

    dv = sum_{i > 0} v_i (v_i^T dA v) / (lambda_0 - lambda_i); the sign is fixed so that the
    largest-magnitude entry is positive (piecewise constant, so it does not enter dv).
    """

    @staticmethod
    def forward(ctx: FunctionCtx, A: Tensor) -> Tensor:
        L, V = torch.linalg.eigh(A)
        v = V[..., :, 0]
        idx = v.abs().argmax(dim=-1, keepdim=True)
        sign = torch.where(v.gather(-1, idx) < 0, -1.0, 1.0).to(v.dtype)
        v = v * sign
        ctx.save_for_backward(L, V, v)
        return v

    @staticmethod
    @once_differentiable
    def backward(ctx: FunctionCtx, g: Tensor) -> Tensor:
        L, V, v = ctx.saved_tensors
        floor = _GAP_RTOL * L.abs().amax(dim=-1, keepdim=True) + _TINY
        gap = (L[..., 1:] - L[..., :1]).clamp_min(floor)
        rest = V[..., :, 1:]
        coeff = -(rest.mT @ g[..., None]).squeeze(-1) / gap
        X = (rest @ coeff[..., None]) * v[..., None, :]
        return 0.5 * (X + X.mT)


def _smallest_eigenvector(A: Tensor) -> Tensor:
    """Eigenvector of the smallest eigenvalue, (..., n, n) symmetric float64 -> (..., n)."""
    return _SmallestEigvecFn.apply(A)


class _PolarSO3Fn(torch.autograd.Function):
    """Q = U D V^T, D = diag(1, 1, det(U V^T)), on float64 (..., 3, 3).

    With U' = U D, signed s' = D s and C = U'^T dM V: dQ = U' W V^T,
    W_ij = (C_ij - C_ji) / (s'_i + s'_j); the VJP is X_ij = (Gh_ij - Gh_ji) / (s'_i + s'_j).
    """

    @staticmethod
    def forward(ctx: FunctionCtx, M: Tensor) -> Tensor:
        U, S, Vh = torch.linalg.svd(M)
        d = torch.where(torch.linalg.det(U @ Vh) < 0, -1.0, 1.0).to(M.dtype)
        U = torch.cat([U[..., :2], U[..., 2:] * d[..., None, None]], dim=-1)
        S = torch.cat([S[..., :2], S[..., 2:] * d[..., None]], dim=-1)
        ctx.save_for_backward(U, S, Vh)
        return U @ Vh

    @staticmethod
    @once_differentiable
    def backward(ctx: FunctionCtx, G: Tensor) -> Tensor:
        U, S, Vh = ctx.saved_tensors
        Gh = U.mT @ G @ Vh.mT
        den = S[..., :, None] + S[..., None, :]
        floor = _GAP_RTOL * S.abs().amax(dim=-1)[..., None, None] + _TINY
        den = torch.where(den < 0, den.clamp_max(-floor), den.clamp_min(floor))
        return U @ ((Gh - Gh.mT) / den) @ Vh


def _polar_so3(M: Tensor) -> Tensor:
    """Nearest rotation (special orthogonal polar factor), float64 (..., 3, 3)."""
    return _PolarSO3Fn.apply(M)
