"""Pure tensor operators: the IHLS solver, dense or on Kronecker-structured epipolar rows."""

from twoview.ops._ihls_robust import robust_weights
from twoview.ops._ihls_rows import EpipolarRows
from twoview.ops.ihls import Backward, IHLSResult, ihls, ihls_solve

__all__ = ["Backward", "EpipolarRows", "IHLSResult", "ihls", "ihls_solve", "robust_weights"]
