"""OpenCV essential-matrix baselines: LoFTR's RANSAC protocol and MAGSAC++.

Match order: the matches are passed to OpenCV in the order given (for our datasets, match
index order) and never shuffled. OpenCV's RANSAC and USAC results depend on that order
(``cv2.setRNGSeed`` does not change them), but are deterministic for a fixed order, so a
benchmark run is reproducible.

Three estimators:

* ``ransac``: the LoFTR / SuperGlue protocol exactly, for the paper's RANSAC numbers.
* ``magsac``: the paper's MAGSAC++ baseline, ``cv2.USAC_MAGSAC`` on the same K-normalised
  points, threshold 5 px / mean focal (the paper raised MAGSAC++'s sigma from 1 to 5).
* ``magsac_px``: the strongest OpenCV configuration for E, pixel points with both K passed
  to the two-camera ``findEssentialMat`` overload (threshold in pixels).
"""

from __future__ import annotations

from typing import Any

import cv2
import numpy as np

from twoview.errors import UsageError
from twoview.estimators.base import Estimator, EstimatorFailure, EstimatorResult, register

__all__ = [
    "MagsacEstimator",
    "MagsacPxEstimator",
    "RansacEstimator",
    "essential_to_fundamental",
    "mean_focal",
    "normalize_by_intrinsics",
    "recover_pose_best",
]


def normalize_by_intrinsics(x: np.ndarray, K: np.ndarray) -> np.ndarray:
    """K-normalised coordinates ((u - cx) / fx, (v - cy) / fy), as LoFTR computes them.

    Args:
        x: (N, 2) pixel coordinates.
        K: (3, 3) intrinsics (skew is ignored, as in LoFTR).

    Returns:
        (N, 2) float64 normalised coordinates.
    """
    return (x - K[[0, 1], [2, 2]][None]) / K[[0, 1], [0, 1]][None]


def mean_focal(K0: np.ndarray, K1: np.ndarray) -> float:
    """mean(fx0, fy0, fx1, fy1), the pixel-to-normalised threshold scale of LoFTR."""
    return float(np.mean([K0[0, 0], K0[1, 1], K1[0, 0], K1[1, 1]]))


def essential_to_fundamental(E: np.ndarray, K0: np.ndarray, K1: np.ndarray) -> np.ndarray:
    """F = K1^-T E K0^-1, scaled to unit Frobenius norm. Shapes (3, 3)."""
    F = np.linalg.solve(K1.T, E) @ np.linalg.inv(K0)
    return F / max(float(np.linalg.norm(F)), 1e-300)


def recover_pose_best(
    E: np.ndarray | None, k0: np.ndarray, k1: np.ndarray, mask: np.ndarray | None,
    *, reuse_mask: bool = True,
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, int]:
    """LoFTR's pose selection: ``cv2.recoverPose`` on each 3x3 candidate, most inliers wins.

    ``cv2.recoverPose`` writes its cheirality-passing mask into ``mask`` in place. LoFTR
    passes the same array for every candidate, so a later candidate is voted on only by
    the matches that survived the earlier ones; ``reuse_mask=True`` keeps that behaviour
    (the published protocol), ``False`` gives every candidate a fresh copy of the RANSAC
    mask. (LoFTR's ``1e9`` argument lands in the output slot for R, so no distance
    threshold is passed here either: OpenCV's default applies.)

    Args:
        E: (3k, 3) stacked candidates from ``cv2.findEssentialMat``, or None.
        k0, k1: (N, 2) K-normalised points.
        mask: (N, 1) uint8 RANSAC inlier mask from ``findEssentialMat``, or None.
        reuse_mask: LoFTR's in-place mask behaviour (see above).

    Returns:
        R (3, 3), t (3,) unit, E (3, 3) of the chosen candidate, its inlier mask (N,) bool
        and the number of cheirality inliers.

    Raises:
        EstimatorFailure: if E is None or empty, or no candidate has an inlier.
    """
    if E is None or E.size == 0:
        raise EstimatorFailure("findEssentialMat returned no E")
    if mask is None:
        mask = np.ones((k0.shape[0], 1), dtype=np.uint8)
    mask = np.ascontiguousarray(mask, dtype=np.uint8).reshape(-1, 1)
    eye = np.eye(3)
    best = None
    best_n = 0
    for cand in np.split(E, E.shape[0] // 3):
        m = mask if reuse_mask else mask.copy()
        n, R, t, m_out = cv2.recoverPose(cand, k0, k1, eye, mask=m)
        if n > best_n:
            best_n = int(n)
            best = (R, t[:, 0], cand, m_out.ravel() > 0)
    if best is None:
        raise EstimatorFailure("recoverPose found no candidate with a cheirality inlier")
    R, t, E_best, inl = best
    t = t / max(float(np.linalg.norm(t)), 1e-300)
    return np.asarray(R, np.float64), np.asarray(t, np.float64), E_best, inl, best_n


class _KNormalizedEssential(Estimator):
    """``cv2.findEssentialMat`` on K-normalised points with threshold = thr_px / mean focal."""

    method: int = cv2.RANSAC
    min_matches = 5
    reported = ("threshold_px",)

    def __init__(
        self, threshold_px: float, prob: float, max_iters: int, reuse_mask: bool
    ) -> None:
        if not threshold_px > 0:
            raise UsageError(f"threshold_px must be > 0, got {threshold_px}")
        if not 0 < prob < 1:
            raise UsageError(f"prob must lie in (0, 1), got {prob}")
        self.threshold_px = float(threshold_px)
        self.prob = float(prob)
        self.max_iters = int(max_iters)
        self.reuse_mask = bool(reuse_mask)

    def threshold(self, K0: np.ndarray, K1: np.ndarray) -> float:
        """Threshold in K-normalised units: threshold_px / mean(fx0, fy0, fx1, fy1)."""
        return self.threshold_px / mean_focal(K0, K1)

    def _estimate(
        self, x0: np.ndarray, x1: np.ndarray, K0: np.ndarray, K1: np.ndarray,
        tau: np.ndarray | None,
    ) -> EstimatorResult:
        k0 = normalize_by_intrinsics(x0, K0)
        k1 = normalize_by_intrinsics(x1, K1)
        thr = self.threshold(K0, K1)
        E, mask = cv2.findEssentialMat(
            k0, k1, np.eye(3), method=self.method, prob=self.prob, threshold=thr,
            maxIters=self.max_iters,
        )
        n_cand = 0 if E is None else E.shape[0] // 3
        R, t, E_best, inl, n_inl = recover_pose_best(E, k0, k1, mask,
                                                     reuse_mask=self.reuse_mask)
        return EstimatorResult(
            R=R, t=t, E=E_best, F=essential_to_fundamental(E_best, K0, K1), inliers=inl,
            success=True, info={"threshold": thr, "num_candidates": n_cand, "num_inliers": n_inl},
        )


@register("ransac")
class RansacEstimator(_KNormalizedEssential):
    """The LoFTR / SuperGlue RANSAC protocol for relative pose.

    K-normalised points, threshold threshold_px / mean(fx0, fy0, fx1, fy1) (LoFTR: 0.5 px;
    the default 2 px is the value chosen on the validation stream, conf/protocol/ransac.json),
    ``cv2.findEssentialMat(k0, k1, I, threshold, prob=0.99999, method=cv2.RANSAC)`` and,
    for each 3x3 candidate, ``cv2.recoverPose`` keeping the most cheirality inliers (see
    :func:`recover_pose_best`). Fewer than 5 matches or any OpenCV failure is a failure.
    ``inliers`` is the bool mask of the chosen candidate. Matches keep the given order.

    Args:
        threshold_px: inlier threshold in pixels (converted by the mean focal length).
        prob: RANSAC confidence.
        max_iters: maximum RANSAC iterations (OpenCV's default 1000, as in LoFTR).
        reuse_mask: keep LoFTR's in-place mask reuse across candidates.
    """

    name = "ransac"
    method = cv2.RANSAC

    def __init__(
        self, threshold_px: float = 2.0, prob: float = 0.99999, max_iters: int = 1000,
        reuse_mask: bool = True,
    ) -> None:
        super().__init__(threshold_px, prob, max_iters, reuse_mask)


@register("magsac")
class MagsacEstimator(_KNormalizedEssential):
    """The paper's MAGSAC++ baseline: ``cv2.USAC_MAGSAC`` on K-normalised points.

    Same protocol as ``ransac`` (K-normalised points, threshold_px / mean focal,
    ``recoverPose`` per candidate) with ``method=cv2.USAC_MAGSAC``. For MAGSAC++ the
    threshold is the upper bound of the marginalised noise scale sigma; the paper raised it
    from OpenCV's default 1 px to 5 px, which is the default here (5 px / mean focal).

    Args:
        threshold_px: MAGSAC++ sigma bound in pixels (converted by the mean focal length).
        prob: confidence.
        max_iters: maximum iterations (OpenCV's default 1000).
        reuse_mask: LoFTR's in-place mask reuse across candidates.
    """

    name = "magsac"
    method = cv2.USAC_MAGSAC

    def __init__(
        self, threshold_px: float = 5.0, prob: float = 0.99999, max_iters: int = 1000,
        reuse_mask: bool = True,
    ) -> None:
        super().__init__(threshold_px, prob, max_iters, reuse_mask)


@register("magsac_px")
class MagsacPxEstimator(Estimator):
    """MAGSAC++ on pixel coordinates with both intrinsics passed in.

    Calls the two-camera overload that exists in OpenCV 5.1's Python bindings,
    ``cv2.findEssentialMat(x0, x1, K0, None, K1, None, method=cv2.USAC_MAGSAC, prob,
    threshold)``, so the threshold is in pixels (verified: at 5 px it keeps all inliers of
    a 1 px-noise pair, at 1e-3 px almost none). That overload has no ``maxIters``
    argument. The pose comes from ``cv2.recoverPose`` on the K-normalised points, as for
    ``ransac``. For E, MAGSAC++ is more accurate on pixel points with K passed in than on
    K-normalised points at the same pixel threshold, hence this separate estimator.

    Args:
        threshold_px: MAGSAC++ sigma bound in pixels (0.75, chosen on the validation stream:
            conf/protocol/magsac_px.json).
        prob: confidence.
    """

    name = "magsac_px"
    min_matches = 5
    reported = ("threshold_px",)

    def __init__(self, threshold_px: float = 0.75, prob: float = 0.99999) -> None:
        if not threshold_px > 0:
            raise UsageError(f"threshold_px must be > 0, got {threshold_px}")
        if not 0 < prob < 1:
            raise UsageError(f"prob must lie in (0, 1), got {prob}")
        self.threshold_px = float(threshold_px)
        self.prob = float(prob)

    def _estimate(
        self, x0: np.ndarray, x1: np.ndarray, K0: np.ndarray, K1: np.ndarray,
        tau: np.ndarray | None,
    ) -> EstimatorResult:
        E, mask = cv2.findEssentialMat(
            x0, x1, K0, None, K1, None, method=cv2.USAC_MAGSAC, prob=self.prob,
            threshold=self.threshold_px,
        )
        k0 = normalize_by_intrinsics(x0, K0)
        k1 = normalize_by_intrinsics(x1, K1)
        R, t, E_best, inl, n_inl = recover_pose_best(E, k0, k1, mask)
        info: dict[str, Any] = {"threshold_px": self.threshold_px, "num_inliers": n_inl}
        F = essential_to_fundamental(E_best, K0, K1)
        return EstimatorResult(R=R, t=t, E=E_best, F=F, inliers=inl, success=True, info=info)
