"""Non-linear polish of a relative pose: robust, weighted Levenberg-Marquardt on the Sampson error.

A linear (8-point or IHLS) fit minimises an algebraic error over the 8 degrees of freedom of
F, and the pose is read off afterwards. When K is known the pose has 5 (R on SO(3), t on the
unit sphere), and the Sampson error in pixels is the first-order geometric error, so a few
Gauss-Newton steps on that manifold from the linear estimate are the classic final stage of
a two-view estimator (the "gold standard" of Hartley & Zisserman, the final LO of USAC).
OpenCV exposes no such step for a given pose and weights, hence this module.

Convention: X1 = R X0 + t, E = [t]_x R, F = K1^-T E K0^-1, x1^T F x0 = 0 (pixels).
"""

from __future__ import annotations

import torch
from torch import Tensor

from twoview.geometry.epipolar import _homogeneous
from twoview.geometry.linalg import _check_float, _check_shapes, _skew
from twoview.geometry.pose import normalize_keypoints, pose_from_essential

__all__ = ["cheirality_voters", "refine_pose", "weighted_pose_from_essential"]


def _tangent_basis(t: Tensor) -> Tensor:
    """(B, 3, 2) orthonormal basis of the plane orthogonal to the unit (B, 3) t."""
    ex = torch.zeros_like(t)
    ex[:, 0] = 1.0
    ey = torch.zeros_like(t)
    ey[:, 1] = 1.0
    helper = torch.where((t[:, :1].abs() < 0.9), ex, ey)
    b1 = torch.linalg.cross(t, helper)
    b1 = b1 / b1.norm(dim=-1, keepdim=True)
    b2 = torch.linalg.cross(t, b1)
    return torch.stack([b1, b2], dim=-1)


def _fundamental(R: Tensor, t: Tensor, K0inv: Tensor, K1inv: Tensor) -> Tensor:
    return K1inv.mT @ _skew(t) @ R @ K0inv


def _sampson_residual(F: Tensor, x0h: Tensor, x1h: Tensor) -> tuple[Tensor, ...]:
    """Signed Sampson residual (B, N) in pixels, plus the terms its Jacobian reuses."""
    Fx0 = x0h @ F.mT
    Ftx1 = x1h @ F
    num = (x1h * Fx0).sum(-1)
    den2 = (Fx0[..., :2].square().sum(-1) + Ftx1[..., :2].square().sum(-1)).clamp_min(1e-300)
    return num / den2.sqrt(), Fx0, Ftx1, num, den2


def _sampson_jacobian(
    R: Tensor, t: Tensor, basis: Tensor, K0inv: Tensor, K1inv: Tensor, x0h: Tensor,
    x1h: Tensor, outer: Tensor, terms: tuple[Tensor, ...],
) -> Tensor:
    """(B, N, 5) Jacobian of the residual along the tangent moves (R + [w]_x R, t + basis a).

    Closed form: each move changes F by dF_k (B, 5, 3, 3); the residual num / sqrt(den2)
    changes by d num / sqrt(den2) - num d den2 / (2 den2^1.5). Both derivatives are linear
    in dF: d num = <x1 x0^T, dF> (``outer``, the (B, N, 9) flattened x1 x0^T, fixed across
    iterations) and d den2 = 2 (<(F x0)_{:2} x0^T, dF_{:2,:}> + <x1 (F^T x1)_{:2}^T,
    dF_{:,:2}>), so each is a product with a (9, 5) or (6, 5) matrix. Checked against
    forward-mode autograd in the tests.
    """
    _, Fx0, Ftx1, num, den2 = terms
    eye = torch.eye(3, dtype=R.dtype, device=R.device)
    dR = _skew(eye)[None] @ R[:, None]  # (B, 3, 3, 3): [e_k]_x R
    d_rot = _skew(t)[:, None] @ dR
    d_trans = _skew(basis.mT) @ R[:, None]  # (B, 2, 3, 3): [b_k]_x R
    dF = K1inv.mT[:, None] @ torch.cat([d_rot, d_trans], dim=1) @ K0inv[:, None]  # (B,5,3,3)
    dnum = outer @ dF.flatten(-2).mT
    rows = (Fx0[..., :2, None] * x0h[..., None, :]).flatten(-2)  # (B, N, 6)
    cols = (x1h[..., :, None] * Ftx1[..., None, :2]).flatten(-2)  # (B, N, 6)
    dden2 = 2.0 * (rows @ dF[:, :, :2, :].flatten(-2).mT + cols @ dF[:, :, :, :2].flatten(-2).mT)
    return (dnum - 0.5 * (num / den2)[..., None] * dden2) * den2.rsqrt()[..., None]


def _robust_cost(e: Tensor, weights: Tensor, kernel_px: float | None) -> tuple[Tensor, Tensor]:
    """Per-pair cost (B,) and the IRLS weights (B, N) of the (optionally Cauchy) loss."""
    if kernel_px is None:
        return (weights * e.square()).sum(-1), weights
    c2 = kernel_px * kernel_px
    rho = 0.5 * c2 * torch.log1p(e.square() / c2)
    return (weights * rho).sum(-1), weights / (1.0 + e.square() / c2)


@torch.no_grad()
def refine_pose(
    R: Tensor, t: Tensor, x0: Tensor, x1: Tensor, K0: Tensor, K1: Tensor, weights: Tensor,
    *, iterations: int = 10, kernel_px: float | None = 1.0, damping: float = 1e-4,
) -> tuple[Tensor, Tensor, Tensor]:
    """Polish (R, t) by weighted, robust Levenberg-Marquardt on the pixel Sampson error.

    Minimises sum_n w_n rho(e_n(R, t)) over R in SO(3) and unit t (5 degrees of freedom),
    with e_n the signed Sampson residual of match n in pixels and rho the Cauchy loss of
    scale ``kernel_px`` (plain least squares when None). Each pair keeps its own damping:
    a step is accepted only if it lowers that pair's cost, so the cost never rises and a
    pair that cannot improve keeps its input pose. Runs in float64 without autograd.

    Args:
        R: (B, 3, 3) rotations, t: (B, 3) baselines (any norm; returned unit).
        x0, x1: (B, N, 2) pixel coordinates.
        K0, K1: (B, 3, 3) intrinsics.
        weights: (B, N) non-negative match weights; 0 drops a match (padding).
        iterations: Levenberg-Marquardt steps (0 returns the input, t normalised).
        kernel_px: Cauchy scale in pixels, or None.
        damping: initial Levenberg-Marquardt damping, relative to diag(J^T W J).

    Returns:
        R (B, 3, 3), t (B, 3) unit, and the final cost (B,) in the input dtype
        (float64 inside). Pairs with fewer than 5 positive weights are returned unchanged.

    Raises:
        ValueError: on mismatched shapes, negative or non-finite weights, or bad settings.
        TypeError: on non-floating-point inputs.
    """
    dims = _check_shapes(("R", R, ("B", 3, 3)), ("t", t, ("B", 3)), ("x0", x0, ("B", "N", 2)),
                         ("x1", x1, ("B", "N", 2)), ("K0", K0, ("B", 3, 3)),
                         ("K1", K1, ("B", 3, 3)), ("weights", weights, ("B", "N")))
    dtype = _check_float(("R", R), ("t", t), ("x0", x0), ("x1", x1), ("K0", K0), ("K1", K1),
                         ("weights", weights))
    if iterations < 0:
        raise ValueError(f"refine_pose: iterations must be >= 0, got {iterations}")
    if kernel_px is not None and not kernel_px > 0:
        raise ValueError(f"refine_pose: kernel_px must be > 0 or None, got {kernel_px}")
    if not damping > 0:
        raise ValueError(f"refine_pose: damping must be > 0, got {damping}")
    f64 = torch.float64
    w = weights.to(f64)
    if not bool(torch.isfinite(w).all()) or bool((w < 0).any()):
        raise ValueError("refine_pose: weights must be finite and non-negative")
    R, t = R.to(f64), t.to(f64)
    t = t / t.norm(dim=-1, keepdim=True).clamp_min(1e-300)
    if iterations == 0 or dims["N"] == 0:
        return R.to(dtype), t.to(dtype), torch.zeros(dims["B"], dtype=dtype, device=R.device)
    x0h, x1h = _homogeneous(x0.to(f64)), _homogeneous(x1.to(f64))
    K0inv, K1inv = torch.linalg.inv(K0.to(f64)), torch.linalg.inv(K1.to(f64))
    active = (w > 0).sum(-1) >= 5
    lam = torch.full((dims["B"],), float(damping), dtype=f64, device=R.device)
    eye5 = torch.eye(5, dtype=f64, device=R.device)

    outer = (x1h[..., :, None] * x0h[..., None, :]).flatten(-2)  # (B, N, 9)
    basis = _tangent_basis(t)
    terms = _sampson_residual(_fundamental(R, t, K0inv, K1inv), x0h, x1h)
    cost, irls = _robust_cost(terms[0], w, kernel_px)
    for _ in range(iterations):
        J = _sampson_jacobian(R, t, basis, K0inv, K1inv, x0h, x1h, outer, terms)
        JW = J * irls[..., None]
        H = JW.mT @ J
        g = (JW.mT @ terms[0][..., None])[..., 0]
        diag = torch.diagonal(H, dim1=-2, dim2=-1).clamp_min(1e-12)
        Hd = H + lam[:, None, None] * torch.diag_embed(diag) + 1e-15 * eye5
        step = -torch.linalg.solve(Hd, g[..., None])[..., 0]
        R_new = torch.linalg.matrix_exp(_skew(step[:, :3])) @ R
        t_new = t + (basis @ step[:, 3:, None])[..., 0]
        t_new = t_new / t_new.norm(dim=-1, keepdim=True)
        terms_new = _sampson_residual(_fundamental(R_new, t_new, K0inv, K1inv), x0h, x1h)
        cost_new, irls_new = _robust_cost(terms_new[0], w, kernel_px)
        better = active & torch.isfinite(cost_new) & (cost_new < cost)
        R = torch.where(better[:, None, None], R_new, R)
        t = torch.where(better[:, None], t_new, t)
        basis = _tangent_basis(t)
        terms = tuple(torch.where(better.view(-1, *([1] * (x.ndim - 1))), xn, x)
                      for x, xn in zip(terms, terms_new, strict=True))
        irls = torch.where(better[:, None], irls_new, irls)
        cost = torch.where(better, cost_new, cost)
        lam = torch.where(better, lam * 0.3, lam * 10.0).clamp(1e-12, 1e12)
    return R.to(dtype), t.to(dtype), cost.to(dtype)


def cheirality_voters(weights: Tensor, mask: Tensor, threshold: float) -> Tensor:
    """(B, N) bool: the valid matches whose weight exceeds ``threshold``, or all valid
    matches of a pair where fewer than 5 do. ``weights`` (B, N), ``mask`` (B, N) bool."""
    vote = mask & (weights > threshold)
    return torch.where(vote.sum(-1, keepdim=True) >= 5, vote, mask)


def weighted_pose_from_essential(
    E: Tensor, x0: Tensor, x1: Tensor, K0: Tensor, K1: Tensor, weights: Tensor, mask: Tensor,
    *, vote_threshold: float = 0.5, polish_iterations: int = 10,
    polish_kernel_px: float | None = 1.0,
) -> tuple[Tensor, Tensor]:
    """The pose of a weighted estimate: cheirality vote, then the optional Sampson polish.

    The valid matches whose weight exceeds ``vote_threshold`` vote in
    :func:`pose_from_essential` (all valid matches when fewer than 5 do); then
    :func:`refine_pose` polishes (R, t) with the weights of the valid matches
    (``polish_iterations=0`` skips it). This is the final stage of the learned estimators,
    shared by ``twoview.estimators`` and the Lightning validation so both report the same
    pose.

    Args:
        E: (B, 3, 3) essential matrices, x1n^T E x0n = 0.
        x0, x1: (B, N, 2) pixel matches.
        K0, K1: (B, 3, 3) intrinsics.
        weights: (B, N) per-match weights in [0, 1] (e.g. the head's final gamma).
        mask: (B, N) bool, valid matches.
        vote_threshold: weight above which a match votes in the cheirality check.
        polish_iterations, polish_kernel_px: see :func:`refine_pose` (iterations, kernel_px).

    Returns:
        R: (B, 3, 3), t: (B, 3) unit, float64.
    """
    _check_shapes(("E", E, ("B", 3, 3)), ("weights", weights, ("B", "N")),
                  ("mask", mask, ("B", "N")), ("x0", x0, ("B", "N", 2)))
    f64 = torch.float64
    mask = mask.bool()
    weights = torch.where(mask, weights.to(f64).nan_to_num(0.0).clamp_min(0.0), 0.0)
    R, t = pose_from_essential(E.to(f64), normalize_keypoints(x0.to(f64), K0.to(f64)),
                               normalize_keypoints(x1.to(f64), K1.to(f64)),
                               cheirality_voters(weights, mask, vote_threshold))
    if polish_iterations > 0:
        R, t, _ = refine_pose(R, t, x0.to(f64), x1.to(f64), K0.to(f64), K1.to(f64), weights,
                              iterations=polish_iterations, kernel_px=polish_kernel_px)
    return R, t
