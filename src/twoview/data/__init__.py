"""Datasets and collation: the embedded synthetic two-view dataset, ScanNet and MegaDepth
image pairs, :class:`CalibratedPairs` (any folder of calibrated pairs), :class:`MatchedPairs`
(an image-pair dataset run through a matcher) and :class:`MatchCacheDataset` (a built match
cache)."""

from twoview.data.collate import collate_pairs
from twoview.data.match_cache import MatchCacheDataset
from twoview.data.matched import MatchedPairs
from twoview.data.megadepth import MegaDepth1500, MegaDepthDataset
from twoview.data.pairs import CalibratedPairs
from twoview.data.rendered import RenderedTwoView
from twoview.data.rendered_hard import Hardness
from twoview.data.scannet import ScanNet1500, ScanNetDataset
from twoview.data.synthetic import (
    SPLIT_CODES,
    SPLITS,
    SyntheticConfig,
    SyntheticTwoView,
    generate_pair,
    resolve_split,
)
from twoview.data.synthetic_outliers import OUTLIER_TYPE_NAMES, SYNTHETIC_TAU_SCHEMA

__all__ = [
    "OUTLIER_TYPE_NAMES",
    "CalibratedPairs",
    "MatchCacheDataset",
    "MatchedPairs",
    "MegaDepth1500",
    "MegaDepthDataset",
    "Hardness",
    "RenderedTwoView",
    "SPLITS",
    "SPLIT_CODES",
    "SYNTHETIC_TAU_SCHEMA",
    "ScanNet1500",
    "ScanNetDataset",
    "SyntheticConfig",
    "SyntheticTwoView",
    "collate_pairs",
    "generate_pair",
    "resolve_split",
]
