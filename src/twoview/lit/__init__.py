"""Lightning glue: modules and data modules."""

from twoview.lit.datamodule import SyntheticDataModule
from twoview.lit.geometry_head import GeometryHeadModule

__all__ = ["GeometryHeadModule", "SyntheticDataModule"]
