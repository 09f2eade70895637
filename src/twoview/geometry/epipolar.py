"""Epipolar constraint, the weighted 8-point estimator and epipolar distances.

Convention throughout: ``x1^T F x0 = 0`` for matches x0 (view 0) <-> x1 (view 1), and
``f = F.flatten()`` (row-major), so a design-matrix row is kron(x1_h, x0_h).
"""

from __future__ import annotations

import math

import torch
from torch import Tensor

from twoview.geometry.linalg import (
    _check_float,
    _check_shapes,
    _safe_norm,
    _smallest_eigenvector,
    project_rank2,
)


def _homogeneous(x: Tensor) -> Tensor:
    return torch.cat([x, torch.ones_like(x[..., :1])], dim=-1)


def design_matrix(x0: Tensor, x1: Tensor) -> Tensor:
    """Rows kron(x1_h, x0_h), so that ``design_matrix(x0, x1) @ F.flatten() = x1^T F x0``.

    A row is [x'x, x'y, x', y'x, y'y, y', x, y, 1] with (x, y) = x0 and (x', y') = x1.

    Args:
        x0: (B, N, 2) points in view 0.
        x1: (B, N, 2) matching points in view 1.

    Returns:
        (B, N, 9) design matrix, promoted dtype of the inputs.
    """
    _check_shapes(("x0", x0, ("B", "N", 2)), ("x1", x1, ("B", "N", 2)))
    dtype = _check_float(("x0", x0), ("x1", x1))
    h0 = _homogeneous(x0.to(dtype))
    h1 = _homogeneous(x1.to(dtype))
    return (h1[..., :, None] * h0[..., None, :]).flatten(-2)


def normalize_points(x: Tensor, weights: Tensor | None = None) -> tuple[Tensor, Tensor]:
    """Hartley normalisation: centroid to the origin, mean distance to it sqrt(2).

    With ``weights`` the centroid and the mean distance are weighted averages, so points
    of zero weight (padding) do not influence ``T``. They are still transformed.

    Args:
        x: (B, N, 2) points.
        weights: optional (B, N) non-negative weights; a bool mask counts as 0 / 1.

    Returns:
        x_n: (B, N, 2) normalised points, with x_n_h = T x_h.
        T: (B, 3, 3) similarity transform [[s, 0, -s cx], [0, s, -s cy], [0, 0, 1]].
    """
    items = [("x", x, ("B", "N", 2))]
    if weights is not None:
        if weights.dtype == torch.bool:
            weights = weights.to(x.dtype if x.is_floating_point() else torch.float32)
        items.append(("weights", weights, ("B", "N")))
    _check_shapes(*items)
    dtype = _check_float(*[(name, t) for name, t, _ in items])
    x = x.to(dtype)
    if weights is None:
        w = torch.ones_like(x[..., 0])
    else:
        w = weights.to(dtype)
    wsum = w.sum(dim=-1, keepdim=True).clamp_min(torch.finfo(dtype).tiny)
    center = (w[..., None] * x).sum(dim=-2) / wsum  # (B, 2)
    d = x - center[:, None, :]
    mean_dist = (w * _safe_norm(d, dim=-1)).sum(dim=-1) / wsum[..., 0]
    # Degenerate sets (all points on the centroid) keep a finite scale.
    scale = math.sqrt(2.0) / mean_dist.clamp_min(torch.finfo(dtype).eps)
    x_n = d * scale[:, None, None]
    zero = torch.zeros_like(scale)
    one = torch.ones_like(scale)
    T = torch.stack(
        [
            scale, zero, -scale * center[:, 0],
            zero, scale, -scale * center[:, 1],
            zero, zero, one,
        ],
        dim=-1,
    ).unflatten(-1, (3, 3))  # fmt: skip
    return x_n, T


def _unit_frobenius_positive(F: Tensor) -> Tensor:
    """Scale (B, 3, 3) to unit Frobenius norm with its largest-|.| entry positive."""
    flat = F.flatten(-2)
    flat = flat / _safe_norm(flat, dim=-1)[..., None]
    idx = flat.abs().argmax(dim=-1, keepdim=True)
    sign = torch.where(flat.gather(-1, idx) < 0, -1.0, 1.0).to(flat.dtype)
    return (flat * sign).unflatten(-1, (3, 3))


def weighted_eight_point(x0: Tensor, x1: Tensor, weights: Tensor | None = None) -> Tensor:
    """Weighted normalised 8-point algorithm, minimising sum_n (w_n (A f)_n)^2, ||f|| = 1.

    Each view is Hartley-normalised with the weights, the rows of the design matrix are
    multiplied by the weights, f is the eigenvector of the smallest eigenvalue of
    A_w^T A_w (float64), it is projected to rank 2 and de-normalised (T1^T F_n T0).

    Output convention: unit Frobenius norm, and the entry of largest magnitude positive.
    Differentiable w.r.t. ``x0``, ``x1`` and ``weights`` (the sign fix is piecewise
    constant). Zero weights mark padding; fewer than 8 non-zero weights (or a degenerate
    configuration) gives an arbitrary but finite F.

    Args:
        x0: (B, N, 2) points in view 0, N >= 8.
        x1: (B, N, 2) matching points in view 1.
        weights: optional (B, N) non-negative match weights; all ones when None.

    Returns:
        (B, 3, 3) fundamental matrix with x1^T F x0 = 0, promoted dtype of the inputs.
    """
    items = [("x0", x0, ("B", "N", 2)), ("x1", x1, ("B", "N", 2))]
    if weights is not None:
        items.append(("weights", weights, ("B", "N")))
    _check_shapes(*items)
    dtype = _check_float(*[(name, t) for name, t, _ in items])
    if x0.shape[1] < 8:
        raise ValueError(f"x0: expected shape (B, N>=8, 2), got {tuple(x0.shape)}")
    f64 = torch.float64
    w = None if weights is None else weights.to(f64)
    x0n, T0 = normalize_points(x0.to(f64), w)
    x1n, T1 = normalize_points(x1.to(f64), w)
    A = design_matrix(x0n, x1n)
    if w is not None:
        A = A * w[..., None]
    f = _smallest_eigenvector(A.mT @ A)
    Fn = project_rank2(f.unflatten(-1, (3, 3)))
    F = T1.mT @ Fn @ T0
    return _unit_frobenius_positive(F).to(dtype)


def _epipolar_terms(x0: Tensor, x1: Tensor, F: Tensor) -> tuple[Tensor, Tensor, Tensor]:
    """Residual x1^T F x0 (B, N) and the squared line normals |(F x0)_xy|^2, |(F^T x1)_xy|^2."""
    h0 = _homogeneous(x0)
    h1 = _homogeneous(x1)
    Fx0 = h0 @ F.mT  # (B, N, 3): epipolar lines in view 1
    Ftx1 = h1 @ F  # (B, N, 3): epipolar lines in view 0
    r = (h1 * Fx0).sum(dim=-1)
    return r, Fx0[..., :2].square().sum(-1), Ftx1[..., :2].square().sum(-1)


def _check_distance_args(x0: Tensor, x1: Tensor, F: Tensor) -> torch.dtype:
    _check_shapes(("x0", x0, ("B", "N", 2)), ("x1", x1, ("B", "N", 2)), ("F", F, ("B", 3, 3)))
    return _check_float(("x0", x0), ("x1", x1), ("F", F))


def sampson_distance(
    x0: Tensor, x1: Tensor, F: Tensor, *, squared: bool = False, eps: float = 1e-12
) -> Tensor:
    """First-order geometric (Sampson) error of each match, in the units of the points.

    d^2 = (x1^T F x0)^2 / ((F x0)_1^2 + (F x0)_2^2 + (F^T x1)_1^2 + (F^T x1)_2^2).
    Same quantity as kornia's ``sampson_epipolar_distance(x0, x1, F)`` (whose pts2^T F pts1
    convention puts x0 first), except that kornia defaults to squared and adds ``eps``.

    Args:
        x0: (B, N, 2) points in view 0.
        x1: (B, N, 2) matching points in view 1.
        F: (B, 3, 3) fundamental matrices, x1^T F x0 = 0.
        squared: return d^2 instead of d.
        eps: floor on the denominator (a clamp, not an added term).

    Returns:
        (B, N) distances, promoted dtype of the inputs. The unsquared form is computed as
        |r| / sqrt(den) so its gradient is finite at exact zero residual.
    """
    dtype = _check_distance_args(x0, x1, F)
    r, n1, n0 = _epipolar_terms(x0.to(dtype), x1.to(dtype), F.to(dtype))
    den = (n1 + n0).clamp_min(eps)
    if squared:
        return r.square() / den
    return r.abs() * den.rsqrt()


def symmetric_epipolar_distance(
    x0: Tensor, x1: Tensor, F: Tensor, *, squared: bool = False, eps: float = 1e-12
) -> Tensor:
    """Symmetric epipolar distance: point-to-epipolar-line distances in both views.

    d^2 = r^2 / |(F x0)_xy|^2 + r^2 / |(F^T x1)_xy|^2 with r = x1^T F x0, i.e. the sum of
    the squared distances of x1 to the line F x0 and of x0 to the line F^T x1 (kornia's
    ``symmetrical_epipolar_distance`` with squared=True). The unsquared value is sqrt(d^2).

    Args:
        x0: (B, N, 2) points in view 0.
        x1: (B, N, 2) matching points in view 1.
        F: (B, 3, 3) fundamental matrices, x1^T F x0 = 0.
        squared: return d^2 instead of d.
        eps: floor on each line-normal denominator (a clamp, not an added term).

    Returns:
        (B, N) distances, promoted dtype of the inputs.
    """
    dtype = _check_distance_args(x0, x1, F)
    r, n1, n0 = _epipolar_terms(x0.to(dtype), x1.to(dtype), F.to(dtype))
    inv = 1.0 / n1.clamp_min(eps) + 1.0 / n0.clamp_min(eps)
    if squared:
        return r.square() * inv
    return r.abs() * inv.sqrt()


def _check_conversion_args(M: Tensor, name: str, K0: Tensor, K1: Tensor) -> torch.dtype:
    _check_shapes((name, M, ("B", 3, 3)), ("K0", K0, ("B", 3, 3)), ("K1", K1, ("B", 3, 3)))
    return _check_float((name, M), ("K0", K0), ("K1", K1))


def essential_from_fundamental(F: Tensor, K0: Tensor, K1: Tensor) -> Tensor:
    """E = K1^T F K0, so that x1n^T E x0n = 0 for K-normalised points.

    Args:
        F: (B, 3, 3) fundamental matrices.
        K0: (B, 3, 3) intrinsics of view 0.
        K1: (B, 3, 3) intrinsics of view 1.

    Returns:
        (B, 3, 3) essential matrices (not normalised), promoted dtype of the inputs.
    """
    dtype = _check_conversion_args(F, "F", K0, K1)
    return K1.to(dtype).mT @ F.to(dtype) @ K0.to(dtype)


def fundamental_from_essential(E: Tensor, K0: Tensor, K1: Tensor) -> Tensor:
    """F = K1^-T E K0^-1 (inverses in float64).

    Args:
        E: (B, 3, 3) essential matrices.
        K0: (B, 3, 3) invertible intrinsics of view 0.
        K1: (B, 3, 3) invertible intrinsics of view 1.

    Returns:
        (B, 3, 3) fundamental matrices (not normalised), promoted dtype of the inputs.

    Raises:
        torch.linalg.LinAlgError: when an intrinsics matrix is singular.
    """
    dtype = _check_conversion_args(E, "E", K0, K1)
    f64 = torch.float64
    K0inv = torch.linalg.inv(K0.to(f64))
    K1inv = torch.linalg.inv(K1.to(f64))
    return (K1inv.mT @ E.to(f64) @ K0inv).to(dtype)
