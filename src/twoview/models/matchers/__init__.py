"""Matchers: images in, pixel correspondences with side features out (:class:`Matches`).

Layering: ``models.matchers`` builds on ``geometry`` only; datasets receive a matcher
object (``twoview.data.MatchedPairs``) and never import this package.
"""

from twoview.models.matchers.base import TAU_CHANNELS, Matcher, Matches, pad_matches
from twoview.models.matchers.lightglue import LightGlueMatcher
from twoview.models.matchers.loftr import LoFTRMatcher
from twoview.models.matchers.loftr_loss import LoFTRLoss
from twoview.models.matchers.loftr_supervision import coarse_supervision, fine_supervision
from twoview.models.matchers.sift import SIFTMatcher

__all__ = [
    "TAU_CHANNELS",
    "LightGlueMatcher",
    "LoFTRLoss",
    "LoFTRMatcher",
    "Matcher",
    "Matches",
    "SIFTMatcher",
    "coarse_supervision",
    "fine_supervision",
    "pad_matches",
]
