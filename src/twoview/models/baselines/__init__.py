"""Learned baselines as heads with the GeometryHead contract: DFE and ∇-RANSAC."""

from twoview.models.baselines.dfe import DFEHead, masked_softmax
from twoview.models.baselines.gradransac import (
    ExpectedTwoViewLoss,
    GradRansacHead,
    gumbel_topk_khot,
    msac_scores,
)

__all__ = [
    "DFEHead",
    "ExpectedTwoViewLoss",
    "GradRansacHead",
    "gumbel_topk_khot",
    "masked_softmax",
    "msac_scores",
]
