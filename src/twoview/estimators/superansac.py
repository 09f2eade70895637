"""SupeRANSAC (``pysuperansac==1.0``, the optional ``superansac`` extra) as a peer of PoseLib.

The call, per pair:

* ``pysuperansac.estimateEssentialMatrix(correspondences, K0, K1, image_sizes, [], config)``
  on pixel correspondences ``[u0, v0, u1, v1]`` with both intrinsics. The library normalises
  the points by K and divides ``inlier_threshold`` (pixels) by the mean focal length
  ``(fx0 + fy0 + fx1 + fy1) / 4`` itself.
* ``config``: MAGSAC++ scoring, the PROSAC sampler, NestedRANSAC local optimisation, the
  library's default final optimisation (iterated least squares) and termination
  (``confidence``), ``min_iterations`` to ``max_iterations`` iterations.
* PROSAC draws from the matches in the order given, best first; it does not sort by
  ``probabilities`` (those feed only the importance and AR samplers, which are not used
  here). The matches are therefore sorted by ``tau[:, 0]``, the per-match confidence of our
  contract (LightGlue's match confidence, LoFTR's coarse confidence, SIFT's 1 - ratio; the
  synthetic ``conf`` channel, higher for inliers on average but overlapping the outliers),
  highest first, with a stable sort. Without ``tau`` (or with ``prosac=False``)
  the uniform sampler runs on the matches as given.
* The pose: ``cv2.recoverPose`` on the K-normalised SupeRANSAC inliers,
  :func:`twoview.estimators.opencv.recover_pose_best` (the shared cheirality vote of the
  OpenCV estimators).

Library behaviour that this wrapper works around (pysuperansac 1.0):

* ``estimateEssentialMatrix`` divides ``config.inlier_threshold`` in place (the settings are
  passed by reference), so a settings object reused for a second pair would run at a
  threshold shrunk by the mean focal once more. A fresh ``RANSACSettings`` is built per call.
* ``image_sizes`` must have 4 entries; with the sampler, scoring and local optimisation
  used here the library only checks their number (it reads them for NAPSAC, progressive
  NAPSAC, GC-RANSAC, grid scoring, AC-RANSAC and space partitioning). The estimator slot
  passes no image size (``estimator(x0, x1, K0, K1, tau)``), so a bound is derived from K
  and the points: width ``max(2 cx, max u + 1)``, height ``max(2 cy, max v + 1)`` per view.
* Fewer than 6 correspondences raise ``ValueError`` inside the library: ``min_matches`` is 6,
  so such a pair is a failure before the call. Any ``ValueError`` / ``RuntimeError`` the
  library raises on a degenerate pair is a failure of that pair (``success=False``), and so
  is a result with fewer than 5 inliers (the library returns the identity and no inliers).
* The sampler's generator is seeded from ``std::random_device`` on every call and the
  settings expose no seed, so two calls on the same pair may differ; there is no ``seed``
  argument because none could be honoured. Report its rows with the spread over reruns.

Not worked around: in pysuperansac 1.0 the minimal stage of ``estimateEssentialMatrix``
(five-point samples) returns models that fit their own sample but not the other matches, even
on noise-free outlier-free pairs (``estimateFundamentalMatrix`` on the same matches does not
have this problem). The estimate then rests on the NestedRANSAC local optimisation
recovering from a rough model, which fails more often as the outlier ratio grows; with
``local_optimization=Nothing`` almost no pair is solved. More iterations or a better PROSAC
order (even the true inlier labels) do not remove it.
"""

from __future__ import annotations

import importlib
from types import ModuleType
from typing import Any

import numpy as np

from twoview.errors import UsageError
from twoview.estimators.base import Estimator, EstimatorFailure, EstimatorResult, register
from twoview.estimators.opencv import (
    essential_to_fundamental,
    normalize_by_intrinsics,
    recover_pose_best,
)

__all__ = ["SupeRansacEstimator", "image_sizes"]

INSTALL = 'pip install -e ".[superansac]"'
"""How to install the optional dependency (pysuperansac 1.0: a CPython 3.11 x86-64 Linux
wheel, glibc >= 2.35)."""


def _library() -> ModuleType:
    """The ``pysuperansac`` module.

    Raises:
        UsageError: when it is not installed, naming the install command.
    """
    try:
        return importlib.import_module("pysuperansac")
    except ImportError as err:
        raise UsageError(f"estimator 'superansac' needs pysuperansac ({err}): {INSTALL}") from None


def image_sizes(x0: np.ndarray, x1: np.ndarray, K0: np.ndarray, K1: np.ndarray) -> list[float]:
    """``[w0, h0, w1, h1]`` bounds of the two images from the principal points and the points.

    Args:
        x0, x1: (N, 2) pixel coordinates.
        K0, K1: (3, 3) intrinsics.

    Returns:
        Four positive floats: per view ``max(2 cx, max u + 1)`` and ``max(2 cy, max v + 1)``.
    """
    out: list[float] = []
    for x, K in ((x0, K0), (x1, K1)):
        top = x.max(axis=0) + 1.0 if len(x) else np.zeros(2)
        out += [max(2.0 * float(K[0, 2]), float(top[0]), 1.0),
                max(2.0 * float(K[1, 2]), float(top[1]), 1.0)]
    return out


@register("superansac")
class SupeRansacEstimator(Estimator):
    """``pysuperansac.estimateEssentialMatrix`` (MAGSAC++, PROSAC, NestedRANSAC) + recoverPose.

    Pixel points and both intrinsics go to SupeRANSAC; ``threshold_px`` is its
    ``inlier_threshold`` in pixels (the MAGSAC++ noise bound). With ``tau`` the matches are
    sorted by ``tau[:, 0]`` (highest first) for PROSAC; without it the uniform sampler runs.
    The pose is the cheirality vote of ``cv2.recoverPose`` on the SupeRANSAC inliers. The
    result's ``inliers`` is the (N,) bool mask of the inliers that pass the cheirality test,
    in the given match order; ``info`` has SupeRANSAC's inlier count, iterations, score and
    sampler. Not reproducible bit for bit: see the module docstring.

    Args:
        threshold_px: inlier threshold in pixels, > 0 (chosen on the validation stream:
            conf/protocol/superansac.json).
        min_iterations: iterations always run, >= 1.
        max_iterations: iteration cap, >= min_iterations.
        confidence: RANSAC confidence of the adaptive stopping rule, in (0, 1).
        prosac: PROSAC on the matches sorted by ``tau[:, 0]`` when ``tau`` is given; False:
            uniform sampling always.

    Raises:
        UsageError: a setting out of range, or pysuperansac not installed.
    """

    name = "superansac"
    min_matches = 6
    reported = ("threshold_px",)

    def __init__(
        self, threshold_px: float = 3.0, min_iterations: int = 50, max_iterations: int = 1000,
        confidence: float = 0.99, prosac: bool = True,
    ) -> None:
        if not threshold_px > 0:
            raise UsageError(f"threshold_px must be > 0, got {threshold_px}")
        if not 1 <= int(min_iterations) <= int(max_iterations):
            raise UsageError("need 1 <= min_iterations <= max_iterations, got "
                             f"{min_iterations}, {max_iterations}")
        if not 0 < confidence < 1:
            raise UsageError(f"confidence must lie in (0, 1), got {confidence}")
        _library()  # fail at build time, not on the first pair
        self.threshold_px = float(threshold_px)
        self.min_iterations = int(min_iterations)
        self.max_iterations = int(max_iterations)
        self.confidence = float(confidence)
        self.prosac = bool(prosac)

    def settings_for(self, use_prosac: bool) -> Any:
        """A fresh ``pysuperansac.RANSACSettings`` (the library edits the one it is given)."""
        lib = _library()
        cfg = lib.RANSACSettings()
        cfg.inlier_threshold = self.threshold_px
        cfg.min_iterations = self.min_iterations
        cfg.max_iterations = self.max_iterations
        cfg.confidence = self.confidence
        cfg.scoring = lib.ScoringType.MAGSAC
        cfg.sampler = lib.SamplerType.PROSAC if use_prosac else lib.SamplerType.Uniform
        cfg.local_optimization = lib.LocalOptimizationType.NestedRANSAC
        return cfg

    def _estimate(
        self, x0: np.ndarray, x1: np.ndarray, K0: np.ndarray, K1: np.ndarray,
        tau: np.ndarray | None,
    ) -> EstimatorResult:
        n = x0.shape[0]
        distinct = np.unique(np.hstack([x0, x1]), axis=0).shape[0]
        if distinct < self.min_matches:
            raise EstimatorFailure(f"{distinct} distinct correspondences (< {self.min_matches})")
        use_prosac = self.prosac and tau is not None and tau.shape[1] > 0
        # (N,) permutation: best confidence first for PROSAC, else the given order
        order = np.argsort(-tau[:, 0], kind="stable") if use_prosac else np.arange(n)
        corr = np.ascontiguousarray(np.hstack([x0, x1])[order])  # (N, 4) [u0, v0, u1, v1]
        try:
            E, inl, score, iterations = _library().estimateEssentialMatrix(
                corr, np.ascontiguousarray(K0), np.ascontiguousarray(K1),
                image_sizes(x0, x1, K0, K1), [], config=self.settings_for(use_prosac))
        except (ValueError, RuntimeError, IndexError) as err:
            raise EstimatorFailure(f"pysuperansac: {str(err).strip() or type(err).__name__}"
                                   ) from None
        idx = order[np.asarray(inl, dtype=np.int64)]  # SupeRANSAC inliers, given order
        if idx.size < 5:
            raise EstimatorFailure(f"SupeRANSAC found {idx.size} inliers (< 5)")
        E = np.asarray(E, dtype=np.float64)
        if not (np.isfinite(E).all() and np.linalg.norm(E) > 0):
            raise EstimatorFailure("SupeRANSAC returned a non-finite or zero E")
        mask = np.zeros((n, 1), dtype=np.uint8)
        mask[idx] = 1
        k0 = normalize_by_intrinsics(x0, K0)
        k1 = normalize_by_intrinsics(x1, K1)
        R, t, E_best, inliers, n_cheiral = recover_pose_best(E, k0, k1, mask)
        info = {"threshold_px": self.threshold_px, "num_inliers": int(idx.size),
                "num_cheirality_inliers": n_cheiral, "iterations": int(iterations),
                "score": float(score), "sampler": "PROSAC" if use_prosac else "Uniform"}
        return EstimatorResult(R=R, t=t, E=E_best, F=essential_to_fundamental(E_best, K0, K1),
                               inliers=inliers, success=True, info=info)
