"""Learned models: per-match weight networks, the IHLS solver module and the geometry head.

Layering: ``models`` builds on ``ops`` and ``geometry`` only.
"""

from twoview.models.head import INIT_CHANNELS, REF_CHANNELS, GeometryHead
from twoview.models.hypothesis_init import GuidedHypothesisInit
from twoview.models.poselib_start import PoseLibStart
from twoview.models.solver import IHLSSolver
from twoview.models.weightnet import ContextNorm, MaskedBatchNorm1d, WeightNet

__all__ = [
    "INIT_CHANNELS",
    "REF_CHANNELS",
    "ContextNorm",
    "GeometryHead",
    "GuidedHypothesisInit",
    "IHLSSolver",
    "MaskedBatchNorm1d",
    "PoseLibStart",
    "WeightNet",
]
