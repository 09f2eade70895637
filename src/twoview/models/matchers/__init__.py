"""Matchers: images in, pixel correspondences with side features out (:class:`Matches`).

Layering: ``models.matchers`` builds on ``geometry`` only; datasets receive a matcher
object (``twoview.data.MatchedPairs``) and never import this package.
"""

from twoview.models.matchers.base import TAU_CHANNELS, Matcher, Matches, pad_matches
from twoview.models.matchers.loftr import LoFTRMatcher
from twoview.models.matchers.sift import SIFTMatcher

__all__ = ["TAU_CHANNELS", "LoFTRMatcher", "Matcher", "Matches", "SIFTMatcher", "pad_matches"]
