"""Datasets and collation: the embedded synthetic two-view dataset."""

from twoview.data.collate import collate_pairs
from twoview.data.synthetic import (
    SPLIT_CODES,
    SPLITS,
    SyntheticConfig,
    SyntheticTwoView,
    generate_pair,
    resolve_split,
)
from twoview.data.synthetic_outliers import OUTLIER_TYPE_NAMES

__all__ = [
    "OUTLIER_TYPE_NAMES",
    "SPLITS",
    "SPLIT_CODES",
    "SyntheticConfig",
    "SyntheticTwoView",
    "collate_pairs",
    "generate_pair",
    "resolve_split",
]
