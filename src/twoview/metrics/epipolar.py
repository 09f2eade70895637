"""Match quality against the ground-truth pose: epipolar error and match precision."""

from __future__ import annotations

from typing import Any

import torch
from torch import Tensor

from twoview.geometry import (
    fundamental_from_essential,
    normalize_keypoints,
    sampson_distance,
    skew,
    symmetric_epipolar_distance,
)

__all__ = ["epipolar_errors", "gt_sampson_px", "match_precision"]


@torch.no_grad()
def epipolar_errors(x0: Tensor, x1: Tensor, batch: dict[str, Any]) -> Tensor:
    """LoFTR's match error: squared symmetric epipolar distance of K-normalised points to E_gt.

    Args:
        x0, x1: (B, N, 2) pixel matches.
        batch: with ``K0``, ``K1`` (B, 3, 3) and ``T_0to1`` (B, 4, 4).

    Returns:
        (B, N) float64 errors (compare with LoFTR's 5e-4 ScanNet / 1e-4 MegaDepth threshold).
    """
    f64 = torch.float64
    T = batch["T_0to1"].to(x0.device, f64)
    E = skew(T[:, :3, 3]) @ T[:, :3, :3]
    n0 = normalize_keypoints(x0.to(f64), batch["K0"].to(x0.device, f64))
    n1 = normalize_keypoints(x1.to(f64), batch["K1"].to(x0.device, f64))
    return symmetric_epipolar_distance(n0, n1, E, squared=True)


@torch.no_grad()
def gt_sampson_px(x0: Tensor, x1: Tensor, batch: dict[str, Any]) -> Tensor:
    """Sampson distance in pixels of each match to the ground-truth epipolar geometry.

    Labels the matches of a benchmark without depth (real pairs with only a GT pose): a
    match within a few pixels of F_gt = K1^-T [t]x R K0^-1 is consistent with the pose.

    Args:
        x0, x1: (B, N, 2) pixel matches.
        batch: with ``K0``, ``K1`` (B, 3, 3) and ``T_0to1`` (B, 4, 4).

    Returns:
        (B, N) float64 distances in pixels.
    """
    f64 = torch.float64
    T = batch["T_0to1"].to(x0.device, f64)
    E = skew(T[:, :3, 3]) @ T[:, :3, :3]
    F = fundamental_from_essential(E, batch["K0"].to(x0.device, f64),
                                   batch["K1"].to(x0.device, f64))
    return sampson_distance(x0.to(f64), x1.to(f64), F)


def match_precision(x0: Tensor, x1: Tensor, mask: Tensor, batch: dict[str, Any],
                    threshold: float) -> tuple[Tensor, Tensor]:
    """Per-pair precision (fraction of matches with epipolar error < threshold) and count.

    Args:
        x0, x1: (B, N, 2) pixel matches; mask: (B, N) bool valid entries.
        batch: see :func:`epipolar_errors`.
        threshold: error threshold on the squared normalised symmetric epipolar distance.

    Returns:
        precision (B,) float64 (0 for a pair without matches) and counts (B,) int64.
    """
    err = epipolar_errors(x0, x1, batch)
    good = (err < threshold) & mask
    counts = mask.sum(-1)
    precision = good.sum(-1).double() / counts.clamp_min(1).double()
    return precision, counts
