"""Area under the ROC curve of a score separating two classes (rank statistic, no sklearn).

Example:
    >>> binary_auroc(torch.tensor([0.9, 0.2, 0.7]), torch.tensor([True, False, False]))
    1.0
"""

from __future__ import annotations

import torch
from torch import Tensor

__all__ = ["binary_auroc", "channel_auroc"]


def binary_auroc(scores: Tensor, labels: Tensor) -> float:
    """P(score of a positive > score of a negative), ties counted half (Mann-Whitney U).

    Args:
        scores: (N,) real scores; higher should mean positive.
        labels: (N,) bool.

    Returns:
        AUROC in [0, 1]; 0.5 is chance, below 0.5 means lower scores mark the positives.

    Raises:
        ValueError: on mismatched shapes, non-finite scores, or a missing class.
    """
    if scores.ndim != 1 or labels.shape != scores.shape:
        raise ValueError(f"scores, labels: expected matching (N,), got {tuple(scores.shape)}, "
                         f"{tuple(labels.shape)}")
    s = scores.detach().to(torch.float64)
    if not torch.isfinite(s).all():
        raise ValueError("scores: expected finite values")
    pos = labels.bool()
    n_pos, n_neg = int(pos.sum()), int((~pos).sum())
    if n_pos == 0 or n_neg == 0:
        raise ValueError(f"binary_auroc needs both classes, got {n_pos} positives and "
                         f"{n_neg} negatives")
    values, inverse, counts = torch.unique(s, return_inverse=True, return_counts=True)
    ends = torch.cumsum(counts, 0).to(torch.float64)
    mid_rank = ends - (counts.to(torch.float64) - 1) / 2  # 1-based average rank of each value
    ranks = mid_rank[inverse]
    u = float(ranks[pos].sum()) - n_pos * (n_pos + 1) / 2
    return u / (n_pos * n_neg)


def channel_auroc(tau: Tensor, is_inlier: Tensor, mask: Tensor | None = None) -> list[float]:
    """:func:`binary_auroc` of each channel of ``tau`` for inlier against outlier.

    Args:
        tau: (..., N, C) side features; is_inlier: (..., N) bool; mask: (..., N) bool
            (None: all rows count).

    Returns:
        C AUROCs (higher channel value = inlier).
    """
    if tau.shape[:-1] != is_inlier.shape or (mask is not None and mask.shape != is_inlier.shape):
        raise ValueError(f"tau (..., N, C), is_inlier and mask (..., N): got {tuple(tau.shape)}, "
                         f"{tuple(is_inlier.shape)}, "
                         f"{None if mask is None else tuple(mask.shape)}")
    keep = torch.ones_like(is_inlier, dtype=torch.bool) if mask is None else mask.bool()
    rows, labels = tau[keep], is_inlier[keep]
    return [binary_auroc(rows[:, c], labels) for c in range(tau.shape[-1])]
