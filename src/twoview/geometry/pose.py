"""Relative pose from an essential matrix, and the LoFTR / SuperGlue pose error.

Pose convention: X1 = R X0 + t (T_0to1), E = [t]_x R, x1n^T E x0n = 0.
"""

from __future__ import annotations

import math

import torch
from torch import Tensor

from twoview.geometry.linalg import (
    _check_float,
    _check_shapes,
    _cofactor,
    _polar_so3,
    _safe_norm,
    _skew,
    _smallest_eigenvector,
)


def _rotation_candidates(E: Tensor) -> tuple[Tensor, Tensor, Tensor]:
    """Both rotations and the unit baseline of float64 (B, 3, 3) E, without an SVD backward.

    t is the unit left null vector of E (eigenvector of E E^T with the smallest eigenvalue;
    only the gaps to that eigenvalue enter its gradient). E is reduced to its rank-2 part
    (I - t t^T) E, then Horn's closed form for E = [t]_x R with ||E||_F^2 = 2,
    R = cof(E) - [t]_x E (and cof(E) + [t]_x E for the twisted pair, i.e. -t), is projected
    onto SO(3). For a rank-2 E = U diag(s1, s2, 0) V^T that projection equals
    U W V^T of the SVD decomposition for any s1, s2 > 0, and it is the identity on true
    essential matrices.

    Returns:
        Ra, Rb: (B, 3, 3) rotations with E ~ [t]_x Ra = [-t]_x Rb (exact on the manifold).
        t: (B, 3) unit baseline direction.
    """
    E = E * (math.sqrt(2.0) / _safe_norm(E, dim=(-2, -1)))[:, None, None]
    t = _smallest_eigenvector(E @ E.mT)
    E2 = E - t[:, :, None] * (t[:, None, :] @ E)
    E2 = E2 * (math.sqrt(2.0) / _safe_norm(E2, dim=(-2, -1)))[:, None, None]
    cof = _cofactor(E2)
    tE = _skew(t) @ E2
    return _polar_so3(cof - tE), _polar_so3(cof + tE), t


@torch.no_grad()
def _cheirality_count(R: Tensor, t: Tensor, p0: Tensor, p1: Tensor, mask: Tensor) -> Tensor:
    """Number of matches in front of both cameras for each of K candidate poses.

    Depths (z0, z1) minimise ||z0 R p0 - z1 p1 + t||^2 in closed form; only their signs
    matter, so the shared positive determinant is not divided out. Near-parallel rays
    (sin^2 of the ray angle below 1e-12) do not count.

    Args:
        R: (B, K, 3, 3), t: (B, K, 3), p0, p1: (B, N, 3) homogeneous, mask: (B, N) bool.

    Returns:
        (B, K) int64 counts.
    """
    a = torch.einsum("bkij,bnj->bkni", R, p0)
    b = p1[:, None]
    tt = t[:, :, None, :]
    aa = (a * a).sum(-1)
    bb = (b * b).sum(-1)
    ab = (a * b).sum(-1)
    at = (a * tt).sum(-1)
    bt = (b * tt).sum(-1)
    det = aa * bb - ab * ab
    z0 = ab * bt - at * bb
    z1 = aa * bt - ab * at
    ok = (det > 1e-12 * aa * bb) & (z0 > 0) & (z1 > 0) & mask[:, None, :]
    return ok.sum(dim=-1)


def pose_from_essential(
    E: Tensor, x0n: Tensor, x1n: Tensor, mask: Tensor | None = None
) -> tuple[Tensor, Tensor]:
    """Relative pose (R, t) from an essential matrix with a cheirality check.

    Of the four decompositions {R_a, R_b} x {+t, -t}, the one with the most matches
    (restricted to ``mask``) at positive depth in both cameras is returned; ties go to
    the first in the order (R_a, t), (R_a, -t), (R_b, -t), (R_b, t). E need not be
    exactly essential: the result is the rotation of its SVD decomposition U W V^T (as in
    OpenCV's ``decomposeEssentialMat``) and t its unit left null vector.

    Differentiable w.r.t. ``E`` (the selection is not), with a finite, exact gradient at
    true essential matrices, where two singular values are equal. The scale and sign of
    ``E`` do not matter. Computed in float64, not twice differentiable.

    Args:
        E: (B, 3, 3) essential matrices with x1n^T E x0n = 0.
        x0n: (B, N, 2) K-normalised points in view 0, ((x - c) / f).
        x1n: (B, N, 2) K-normalised points in view 1.
        mask: optional (B, N) bool, matches that take part in the cheirality vote.

    Returns:
        R: (B, 3, 3) rotation, X1 = R X0 + t.
        t: (B, 3) unit translation direction.
    """
    items = [("E", E, ("B", 3, 3)), ("x0n", x0n, ("B", "N", 2)), ("x1n", x1n, ("B", "N", 2))]
    if mask is not None:
        items.append(("mask", mask, ("B", "N")))
    _check_shapes(*items)
    dtype = _check_float(("E", E), ("x0n", x0n), ("x1n", x1n))
    f64 = torch.float64
    Ra, Rb, t = _rotation_candidates(E.to(f64))
    Rs = torch.stack([Ra, Ra, Rb, Rb], dim=1)
    ts = torch.stack([t, -t, -t, t], dim=1)
    p0 = torch.cat([x0n.to(f64), torch.ones_like(x0n[..., :1], dtype=f64)], dim=-1)
    p1 = torch.cat([x1n.to(f64), torch.ones_like(x1n[..., :1], dtype=f64)], dim=-1)
    valid = torch.ones_like(p0[..., 0], dtype=torch.bool) if mask is None else mask != 0
    counts = _cheirality_count(Rs.detach(), ts.detach(), p0, p1, valid)
    best = counts.argmax(dim=1)  # first maximum on ties
    rows = torch.arange(E.shape[0], device=E.device)
    return Rs[rows, best].to(dtype), ts[rows, best].to(dtype)


def normalize_keypoints(x: Tensor, K: Tensor) -> Tensor:
    """Pixel points to K-normalised camera coordinates, K^-1 [x, 1].

    Args:
        x: (B, N, 2) pixel coordinates.
        K: (B, 3, 3) intrinsics.

    Returns:
        (B, N, 2) normalised coordinates.
    """
    _check_shapes(("x", x, ("B", "N", 2)), ("K", K, ("B", 3, 3)))
    dtype = _check_float(("x", x), ("K", K))
    xh = torch.cat([x.to(torch.float64), torch.ones_like(x[..., :1], dtype=torch.float64)], -1)
    xn = xh @ torch.linalg.inv(K.to(torch.float64)).mT
    return (xn[..., :2] / xn[..., 2:]).to(dtype)


def pose_from_fundamental(
    F: Tensor, K0: Tensor, K1: Tensor, x0: Tensor, x1: Tensor, mask: Tensor | None = None
) -> tuple[Tensor, Tensor]:
    """(R, t) from a pixel-frame F: E = K1^T F K0, then :func:`pose_from_essential`.

    Args:
        F: (B, 3, 3) with x1^T F x0 = 0 in pixels.
        K0, K1: (B, 3, 3) intrinsics.
        x0, x1: (B, N, 2) pixel matches for the cheirality vote.
        mask: optional (B, N) bool, the matches that vote.

    Returns:
        R: (B, 3, 3), t: (B, 3) unit.
    """
    E = K1.mT.to(F.dtype) @ F @ K0.to(F.dtype)
    return pose_from_essential(E, normalize_keypoints(x0, K0), normalize_keypoints(x1, K1), mask)


def relative_pose_error(
    R: Tensor, t: Tensor, R_gt: Tensor, t_gt: Tensor, *, ignore_gt_t_thr: float = 0.0
) -> tuple[Tensor, Tensor]:
    """Rotation and translation-direction errors in degrees, exactly as LoFTR computes them.

    err_t = angle(t, t_gt), then min(err_t, 180 - err_t) (the sign of t is not observable);
    err_R = degrees(arccos(clip((tr(R^T R_gt) - 1) / 2, -1, 1))). As in LoFTR, err_t is 0
    when ||t_gt|| < ``ignore_gt_t_thr``. Otherwise a zero-norm ``t`` or ``t_gt`` gives
    err_t = inf, so the pair counts as a failure (LoFTR would give NaN). A metric, not a
    loss: computed in float64 and not meant to be differentiated.

    Args:
        R: (B, 3, 3) estimated rotations.
        t: (B, 3) estimated translations (any scale).
        R_gt: (B, 3, 3) ground-truth rotations.
        t_gt: (B, 3) ground-truth translations.
        ignore_gt_t_thr: ground-truth translations shorter than this get err_t = 0.

    Returns:
        err_R: (B,) rotation error in degrees.
        err_t: (B,) translation-direction error in degrees, in [0, 90] or inf.
    """
    _check_shapes(
        ("R", R, ("B", 3, 3)), ("t", t, ("B", 3)), ("R_gt", R_gt, ("B", 3, 3)),
        ("t_gt", t_gt, ("B", 3)),
    )  # fmt: skip
    dtype = _check_float(("R", R), ("t", t), ("R_gt", R_gt), ("t_gt", t_gt))
    f64 = torch.float64
    R, t, R_gt, t_gt = (x.to(f64) for x in (R, t, R_gt, t_gt))

    n_t = t.norm(dim=-1)
    n_gt = t_gt.norm(dim=-1)
    n = n_t * n_gt
    cos_t = ((t * t_gt).sum(-1) / n.clamp_min(torch.finfo(f64).tiny)).clamp(-1.0, 1.0)
    err_t = torch.rad2deg(torch.arccos(cos_t))
    err_t = torch.minimum(err_t, 180.0 - err_t)
    err_t = torch.where(n > 0, err_t, torch.full_like(err_t, math.inf))
    err_t = torch.where(n_gt < ignore_gt_t_thr, torch.zeros_like(err_t), err_t)

    cos_r = ((R.mT @ R_gt).diagonal(dim1=-2, dim2=-1).sum(-1) - 1.0) / 2.0
    err_R = torch.rad2deg(torch.arccos(cos_r.clamp(-1.0, 1.0)))
    return err_R.to(dtype), err_t.to(dtype)
