"""Pure tensor operators: the implicit IHLS solver."""

from twoview.ops.ihls import IHLSResult, ihls, ihls_solve, robust_weights

__all__ = ["IHLSResult", "ihls", "ihls_solve", "robust_weights"]
