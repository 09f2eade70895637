"""Learned models: per-match weight networks, the IHLS solver module, the starts and the
geometry head.

Layering: ``models`` builds on ``ops`` and ``geometry`` only.
"""

from twoview.models.frame import HeadFrame, StartFit
from twoview.models.guided_start import GuidedStart
from twoview.models.head import INIT_CHANNELS, REF_CHANNELS, GeometryHead
from twoview.models.poselib_start import PoseLibStart
from twoview.models.set_attention import InducedSetAttention
from twoview.models.solver import IHLSSolver
from twoview.models.start import STARTS, EightPointStart, build_start
from twoview.models.weightnet import ContextNorm, MaskedBatchNorm1d, Packing, WeightNet

__all__ = [
    "INIT_CHANNELS",
    "REF_CHANNELS",
    "STARTS",
    "ContextNorm",
    "EightPointStart",
    "GeometryHead",
    "GuidedStart",
    "HeadFrame",
    "IHLSSolver",
    "InducedSetAttention",
    "MaskedBatchNorm1d",
    "Packing",
    "PoseLibStart",
    "StartFit",
    "WeightNet",
    "build_start",
]
