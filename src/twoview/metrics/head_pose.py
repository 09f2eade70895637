"""Pose errors of a geometry head's final estimate (what validation and test report)."""

from __future__ import annotations

from typing import Any

import torch
from torch import Tensor

from twoview.geometry import (
    essential_from_fundamental,
    relative_pose_error,
    weighted_pose_from_essential,
)

__all__ = ["final_pose_errors"]


@torch.no_grad()
def final_pose_errors(
    out: dict[str, Any], matches: dict[str, Any], batch: dict[str, Any], inlier_threshold: float,
    min_matches: int = 0, polish_iterations: int = 0, polish_kernel_px: float | None = 1.0,
) -> tuple[Tensor, Tensor]:
    """(err_R, err_t) in degrees of a head's final estimate F_M, each (B,); inf on failure.

    The pose is :func:`twoview.geometry.weighted_pose_from_essential` of E = K1^T F_M K0 with
    the final weights (the learned estimator's final stage): valid matches whose weight
    exceeds ``inlier_threshold`` vote in the cheirality check, then the optional Sampson
    polish. A non-finite F, or fewer than ``min_matches`` valid matches, is a failure.

    Args:
        out: the head's output (``F`` and ``weights`` lists).
        matches: ``x0``, ``x1`` (B, N, 2) and ``mask`` (B, N) the head ran on.
        batch: ``K0``, ``K1`` (B, 3, 3) and ``T_0to1`` (B, 4, 4).
        inlier_threshold: weight threshold of the vote.
        min_matches: fewer valid matches than this count as a failure.
        polish_iterations, polish_kernel_px: the pose polish (0 iterations: none).
    """
    f64 = torch.float64
    F, mask = out["F"][-1].detach().to(f64), matches["mask"]
    finite = torch.isfinite(F).flatten(1).all(-1)
    F = torch.where(finite[:, None, None], F, torch.eye(3, dtype=f64, device=F.device))
    K0, K1 = batch["K0"].to(f64), batch["K1"].to(f64)
    R, t = weighted_pose_from_essential(
        essential_from_fundamental(F, K0, K1), matches["x0"], matches["x1"], K0, K1,
        out["weights"][-1].detach(), mask, vote_threshold=inlier_threshold,
        polish_iterations=polish_iterations, polish_kernel_px=polish_kernel_px)
    T = batch["T_0to1"].double()
    err_R, err_t = relative_pose_error(R, t, T[:, :3, :3], T[:, :3, 3])
    bad = ~finite | (mask.sum(-1) < min_matches)
    inf = torch.full_like(err_R, float("inf"))
    return torch.where(bad, inf, err_R), torch.where(bad, inf, err_t)
