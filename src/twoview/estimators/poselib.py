"""PoseLib's relative-pose estimator: 5-point LO-RANSAC plus a bundle refinement on pixels.

``poselib.estimate_relative_pose`` (PoseLib 2.0.5) takes pixel correspondences and both
cameras, samples 5-point minimal problems (Nister's solver), scores hypotheses by the
truncated Sampson error with a threshold ``max_epipolar_error`` in pixels, runs local
optimisation on the inliers and finally refines (R, t) with a Cauchy-robust Levenberg-
Marquardt on the Sampson error. It returns the pose as PoseLib's ``CameraPose``, which
maps camera-0 coordinates to camera-1 coordinates, ``X1 = R X0 + t`` (our convention,
checked in tests/estimators/test_poselib.py against the known pose of synthetic pairs).

Determinism: PoseLib's RANSAC draws its samples from its own generator seeded with
``RansacOptions.seed`` (default 0); the seed is passed explicitly, so one call with the same
inputs returns the same pose (tested). As for OpenCV, the match order is kept as given.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from twoview.errors import UsageError
from twoview.estimators.base import Estimator, EstimatorFailure, EstimatorResult, register
from twoview.estimators.opencv import essential_to_fundamental
from twoview.geometry.poselib_bridge import relative_pose

__all__ = ["PoseLibEstimator"]


def _skew(t: np.ndarray) -> np.ndarray:
    return np.array([[0.0, -t[2], t[1]], [t[2], 0.0, -t[0]], [-t[1], t[0], 0.0]])


@register("poselib")
class PoseLibEstimator(Estimator):
    """``poselib.estimate_relative_pose``: LO-RANSAC (5-point) + Sampson-error refinement.

    Pixel points and both intrinsics go to PoseLib unchanged; ``threshold_px`` is PoseLib's
    ``max_epipolar_error`` (a Sampson-error threshold in pixels). The result's ``E`` is
    ``[t]x R`` of the refined pose, ``F`` the matching pixel-frame fundamental matrix and
    ``inliers`` PoseLib's final (N,) bool inlier mask. Fewer than 5 (distinct) matches,
    fewer than 5 inliers or a non-finite pose is a failure, never NaN.

    Args:
        threshold_px: inlier threshold in pixels (``max_epipolar_error``), > 0 (2, chosen
            on the validation stream: conf/protocol/poselib.json).
        max_iterations: RANSAC iteration cap (PoseLib's default 100000).
        min_iterations: RANSAC iterations always run (PoseLib's default 1000).
        success_prob: RANSAC confidence for the adaptive stopping rule, in (0, 1).
        seed: seed of PoseLib's sampler (fixed, so runs are reproducible).
        refine_iterations: Levenberg-Marquardt steps of the final refinement (0: none).
    """

    name = "poselib"
    min_matches = 5
    reported = ("threshold_px",)

    def __init__(
        self, threshold_px: float = 2.0, max_iterations: int = 100000,
        min_iterations: int = 1000, success_prob: float = 0.9999, seed: int = 0,
        refine_iterations: int = 100,
    ) -> None:
        if not threshold_px > 0:
            raise UsageError(f"threshold_px must be > 0, got {threshold_px}")
        if not 0 < success_prob < 1:
            raise UsageError(f"success_prob must lie in (0, 1), got {success_prob}")
        if not 0 <= int(min_iterations) <= int(max_iterations) or int(max_iterations) < 1:
            raise UsageError("need 0 <= min_iterations <= max_iterations and max_iterations "
                             f">= 1, got {min_iterations}, {max_iterations}")
        if int(refine_iterations) < 0 or int(seed) < 0:
            raise UsageError(f"refine_iterations and seed must be >= 0, got "
                             f"{refine_iterations}, {seed}")
        self.threshold_px = float(threshold_px)
        self.max_iterations = int(max_iterations)
        self.min_iterations = int(min_iterations)
        self.success_prob = float(success_prob)
        self.seed = int(seed)
        self.refine_iterations = int(refine_iterations)

    def ransac_options(self) -> dict[str, Any]:
        """The ``ransac_opt`` dict passed to PoseLib."""
        return {"max_epipolar_error": self.threshold_px, "max_iterations": self.max_iterations,
                "min_iterations": self.min_iterations, "success_prob": self.success_prob,
                "seed": self.seed}

    def _estimate(
        self, x0: np.ndarray, x1: np.ndarray, K0: np.ndarray, K1: np.ndarray,
        tau: np.ndarray | None,
    ) -> EstimatorResult:
        distinct = np.unique(np.hstack([x0, x1]), axis=0).shape[0]
        if distinct < self.min_matches:
            # PoseLib "succeeds" on repeated points (any pose fits them): refuse instead
            raise EstimatorFailure(f"{distinct} distinct correspondences (< {self.min_matches})")
        R, t, inl, info = relative_pose(x0, x1, K0, K1, self.ransac_options(),
                                        self.refine_iterations)
        n_inl = int(inl.sum())
        if n_inl < self.min_matches:
            raise EstimatorFailure(f"PoseLib found {n_inl} inliers (< {self.min_matches})")
        norm = float(np.linalg.norm(t))
        if not (np.isfinite(R).all() and np.isfinite(norm) and norm > 0):
            raise EstimatorFailure("PoseLib returned a non-finite or zero-translation pose")
        t = t / norm
        E = _skew(t) @ R
        info_out = {"threshold_px": self.threshold_px, "num_inliers": n_inl,
                    "iterations": int(info.get("iterations", 0)),
                    "refinements": int(info.get("refinements", 0))}
        return EstimatorResult(R=R, t=t, E=E, F=essential_to_fundamental(E, K0, K1),
                               inliers=inl, success=True, info=info_out)
