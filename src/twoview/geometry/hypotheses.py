"""Hypothesize-and-verify building blocks: minimal-sample fundamental matrices and MSAC costs.

Both are batched over pairs (B) and hypotheses (H) and run in float64. Used by the guided
initialisation of the learned head (:class:`twoview.models.GuidedStart`) and by the
∇-RANSAC baseline's scoring.
"""

from __future__ import annotations

import torch
from torch import Tensor

from twoview.geometry.epipolar import design_matrix
from twoview.geometry.linalg import _check_float, _check_shapes

__all__ = ["minimal_sample_fundamentals", "msac_cost"]


def minimal_sample_fundamentals(x0: Tensor, x1: Tensor, idx: Tensor) -> tuple[Tensor, Tensor]:
    """Linear 8-point fundamental matrix of each minimal sample, projected to rank 2.

    The points should already be well conditioned (e.g. Hartley-normalised per pair, as the
    geometry head's working frame); no per-sample normalisation is done. No gradient.

    Args:
        x0: (B, N, 2) points in view 0.
        x1: (B, N, 2) matching points in view 1.
        idx: (B, H, k) int64 indices into N of the H samples of each pair, k >= 8.

    Returns:
        F: (B, H, 3, 3) float64 rank-2 matrices with x1^T F x0 = 0, unit Frobenius norm.
        ok: (B, H) bool, False where the sample is degenerate (a null space of dimension
        > 1, e.g. a repeated index) or the solve is not finite.
    """
    dims = _check_shapes(("x0", x0, ("B", "N", 2)), ("x1", x1, ("B", "N", 2)),
                         ("idx", idx, ("B", "H", "k")))
    _check_float(("x0", x0), ("x1", x1))
    if dims["k"] < 8:
        raise ValueError(f"idx: expected samples of k >= 8 matches, got k={dims['k']}")
    if idx.dtype != torch.int64:
        raise ValueError(f"idx: expected int64 indices, got {idx.dtype}")
    b, h, k = idx.shape
    with torch.no_grad():
        flat = idx.reshape(b, h * k, 1).expand(-1, -1, 2)
        s0 = x0.to(torch.float64).gather(1, flat).reshape(b, h, k, 2)
        s1 = x1.to(torch.float64).gather(1, flat).reshape(b, h, k, 2)
        A = design_matrix(s0.reshape(b * h, k, 2), s1.reshape(b * h, k, 2))
        evals, evecs = torch.linalg.eigh(A.mT @ A)
        U, S, Vh = torch.linalg.svd(evecs[..., 0].reshape(b * h, 3, 3))
        F = U[..., :2] @ (S[..., :2, None] * Vh[..., :2, :])
        F = F / F.flatten(-2).norm(dim=-1).clamp_min(1e-300)[:, None, None]
        # a well-posed sample has exactly one (numerically) zero eigenvalue
        scale = evals[..., -1].clamp_min(1e-300)
        ok = (evals[..., 1] > 1e-10 * scale) & torch.isfinite(F).flatten(-2).all(-1)
    return F.reshape(b, h, 3, 3), ok.reshape(b, h)


def msac_cost(
    F: Tensor, x0: Tensor, x1: Tensor, mask: Tensor, threshold: float,
    weights: Tensor | None = None, chunk: int = 128,
) -> Tensor:
    """Truncated-quadratic (MSAC) cost of each hypothesis: sum_n w_n min(d_n^2, theta^2).

    Args:
        F: (B, H, 3, 3) hypotheses, x1^T F x0 = 0.
        x0, x1: (B, N, 2) matches, in the coordinates of F.
        mask: (B, N) bool, True at valid matches (the others cost nothing).
        threshold: theta, in the units of the points (Sampson distance).
        weights: optional (B, N) non-negative per-match weights; ones when None.
        chunk: hypotheses per pass (bounds the memory at B * chunk * N).

    Returns:
        (B, H) float64 costs (lower is better); differentiable w.r.t. F and weights.
    """
    dims = _check_shapes(("F", F, ("B", "H", 3, 3)), ("x0", x0, ("B", "N", 2)),
                         ("x1", x1, ("B", "N", 2)), ("mask", mask, ("B", "N")))
    if not threshold > 0:
        raise ValueError(f"threshold: must be > 0, got {threshold}")
    f64 = torch.float64
    b, h, n = dims["B"], dims["H"], dims["N"]
    w = (mask != 0).to(f64)
    if weights is not None:
        w = w * weights.to(f64)
    thr2 = float(threshold) ** 2
    ones = torch.ones(b, n, 1, dtype=f64, device=x0.device)
    h0 = torch.cat([x0.to(f64), ones], -1)  # (B, N, 3)
    h1 = torch.cat([x1.to(f64), ones], -1)
    outer = (h1[..., :, None] * h0[..., None, :]).flatten(-2).mT  # (B, 9, N): x1 x0^T
    h0t, h1t = h0.mT, h1.mT
    costs = []
    # per pair, every hypothesis at once as one matrix product: the residual x1^T F x0 from
    # the (9, N) outer products, the first two entries of the epipolar lines F x0 and
    # F^T x1 from (2H, 3) x (3, N) products
    for start in range(0, h, chunk):
        Fc = F[:, start:start + chunk].to(f64)
        c = Fc.shape[1]
        r2 = (Fc.flatten(-2) @ outer).square()  # (B, c, N)
        l1 = (Fc[..., :2, :].reshape(b, 2 * c, 3) @ h0t).square().view(b, c, 2, n).sum(2)
        l0 = (Fc[..., :, :2].mT.reshape(b, 2 * c, 3) @ h1t).square().view(b, c, 2, n).sum(2)
        d2 = r2 / (l1 + l0).clamp_min(1e-12)
        costs.append((d2.clamp_max(thr2) * w[:, None]).sum(-1))
    return torch.cat(costs, dim=1)
