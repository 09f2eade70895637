"""Two-view geometry: epipolar constraint, 8-point estimation, distances and pose.

Conventions: x1^T F x0 = 0, f = F.flatten() (row-major), X1 = R X0 + t (T_0to1).
All functions are batched over a leading B and accept float32 or float64.
"""

from twoview.geometry.epipolar import (
    design_matrix,
    essential_from_fundamental,
    fundamental_from_essential,
    normalize_points,
    sampson_distance,
    symmetric_epipolar_distance,
    weighted_eight_point,
)
from twoview.geometry.linalg import project_rank2, skew
from twoview.geometry.pose import (
    normalize_keypoints,
    pose_from_essential,
    pose_from_fundamental,
    relative_pose_error,
)
from twoview.geometry.refine import refine_pose, weighted_pose_from_essential
from twoview.geometry.warp import warp_with_depth

__all__ = [
    "design_matrix",
    "essential_from_fundamental",
    "fundamental_from_essential",
    "normalize_keypoints",
    "normalize_points",
    "pose_from_essential",
    "pose_from_fundamental",
    "project_rank2",
    "refine_pose",
    "relative_pose_error",
    "sampson_distance",
    "skew",
    "symmetric_epipolar_distance",
    "warp_with_depth",
    "weighted_pose_from_essential",
    "weighted_eight_point",
]
