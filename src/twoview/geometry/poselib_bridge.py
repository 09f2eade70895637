"""PoseLib's calibrated relative-pose RANSAC, called on numpy arrays.

Why PoseLib rather than our own sampler: its 5-point LO-RANSAC (Nister's minimal solver,
truncated-MSAC scoring on the pixel Sampson error, local optimisation and a final
Cauchy-robust refinement on the essential manifold) is a well-kept, fast C++ pipeline. Both
``twoview.estimators.poselib`` (the classic estimator) and the learned head's PROSAC start
(``twoview.models.PoseLibStart``) go through :func:`relative_pose` here.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np
import poselib

__all__ = ["pinhole_camera", "relative_pose"]


def pinhole_camera(K: np.ndarray) -> dict[str, Any]:
    """PoseLib ``PINHOLE`` camera dict of an intrinsics matrix (skew is ignored).

    PoseLib's pinhole model uses only ``params = [fx, fy, cx, cy]``; width and height are
    informative, so they are taken as ``2 cx`` and ``2 cy`` rounded up.

    Args:
        K: (3, 3) intrinsics.

    Returns:
        ``{"model": "PINHOLE", "width", "height", "params": [fx, fy, cx, cy]}``.
    """
    fx, fy, cx, cy = float(K[0, 0]), float(K[1, 1]), float(K[0, 2]), float(K[1, 2])
    return {"model": "PINHOLE", "width": max(1, math.ceil(2 * cx)),
            "height": max(1, math.ceil(2 * cy)), "params": [fx, fy, cx, cy]}


def relative_pose(
    x0: np.ndarray, x1: np.ndarray, K0: np.ndarray, K1: np.ndarray,
    ransac_options: dict[str, Any], refine_iterations: int,
) -> tuple[np.ndarray, np.ndarray, np.ndarray, dict[str, Any]]:
    """``poselib.estimate_relative_pose`` on pixel matches (X1 = R X0 + t, as ours).

    Args:
        x0, x1: (N, 2) float64 pixel matches; with ``progressive_sampling`` in
            ``ransac_options`` their order is PROSAC's (best first).
        K0, K1: (3, 3) intrinsics.
        ransac_options: PoseLib's ``RansacOptions`` keys (``max_epipolar_error`` in px, ...).
        refine_iterations: iterations of PoseLib's final bundle refinement.

    Returns:
        R (3, 3), t (3,) as PoseLib returns it (not normalised), the (N,) bool inlier mask
        (all False when PoseLib reports none) and PoseLib's info dict.
    """
    pose, info = poselib.estimate_relative_pose(
        x0, x1, pinhole_camera(K0), pinhole_camera(K1), ransac_options,
        {"max_iterations": int(refine_iterations)})
    inl = np.asarray(info.get("inliers", []), dtype=bool).reshape(-1)
    if inl.size != x0.shape[0]:
        inl = np.zeros(x0.shape[0], dtype=bool)
    R = np.asarray(pose.R, dtype=np.float64)
    t = np.asarray(pose.t, dtype=np.float64).reshape(3)
    return R, t, inl, info
