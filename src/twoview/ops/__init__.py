"""Pure tensor operators: the implicit IHLS solver and its epipolar fast path."""

from twoview.ops._ihls_epipolar import ihls_solve_epipolar
from twoview.ops.ihls import IHLSResult, ihls, ihls_solve, robust_weights

__all__ = ["IHLSResult", "ihls", "ihls_solve", "ihls_solve_epipolar", "robust_weights"]
