"""Lightning glue: modules and data modules."""

from twoview.lit.datamodule import MatchCacheDataModule, SyntheticDataModule
from twoview.lit.end2end import EndToEndModule
from twoview.lit.geometry_head import GeometryHeadModule
from twoview.lit.image_datamodule import ImagePairDataModule
from twoview.lit.matcher import MatcherModule

__all__ = ["EndToEndModule", "GeometryHeadModule", "ImagePairDataModule",
           "MatchCacheDataModule", "MatcherModule", "SyntheticDataModule"]
