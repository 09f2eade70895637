"""F_0 from PoseLib's 5-point LO-RANSAC, with the learned weights gamma_0 as its PROSAC order.

Why: the weight-guided 8-point search (:class:`twoview.models.GuidedHypothesisInit`) needs
8 inliers per sample and fits the 7 degrees of freedom of F, so on pairs with many
outliers it sometimes settles on a wrong consensus that the refinement cannot leave. With
the intrinsics known, a calibrated 5-point search fits the 5 degrees of freedom of the pose
and needs 5 inliers per sample. PoseLib's progressive sampling (PROSAC) draws its samples
from the best-ranked matches first; ranked by gamma_0 = g_init(p, tau), the learned
weights steer the search, as in ∇-RANSAC, while PoseLib's scoring and local optimisation
stay classic. The start is not differentiable: it only orders and selects matches.

Used as a test-time start (``GeometryHead.forward(..., start=PoseLibStart(...))``, set by
``twoview.estimators.LearnedEstimator``'s ``start="poselib"``); the head's refinement then
runs from it as from any F_0.
"""

from __future__ import annotations

import numpy as np
import torch
from torch import Tensor, nn

from twoview.geometry import fundamental_from_essential, skew, weighted_eight_point
from twoview.geometry.poselib_bridge import relative_pose

__all__ = ["PoseLibStart"]

_MIN_INLIERS = 5
_MIN_CANDIDATES = 32
"""With ``min_weight``, a pair where fewer matches pass keeps its best 32 by gamma_0, so a
pair the net is unsure about still gets a search rather than the 8-point fallback."""


class PoseLibStart(nn.Module):
    """Calibrated PROSAC start F_0 ordered by gamma_0 (see the module docstring).

    Args:
        threshold_px: PoseLib's ``max_epipolar_error`` (Sampson distance, pixels), > 0.
        max_iterations: RANSAC iteration cap (>= 1); PROSAC finds good models early, so a
            low cap trades little accuracy for speed.
        min_iterations: RANSAC iteration floor (<= ``max_iterations``).
        min_weight: only matches with gamma_0 > min_weight take part (0: all valid ones;
            at least the best 32 valid ones by gamma_0). Fewer, cleaner candidates make
            each PoseLib iteration cheaper and let its confidence test stop it earlier.
        refine_iterations: iterations of PoseLib's final refinement (>= 0).
        seed: PoseLib's RANSAC seed.
    """

    def __init__(
        self, threshold_px: float = 2.0, max_iterations: int = 1000, min_iterations: int = 100,
        min_weight: float = 0.0, refine_iterations: int = 100, seed: int = 0,
    ) -> None:
        super().__init__()
        if not threshold_px > 0:
            raise ValueError(f"threshold_px: must be > 0, got {threshold_px}")
        if not 0 <= int(min_iterations) <= int(max_iterations) or int(max_iterations) < 1:
            raise ValueError("need 0 <= min_iterations <= max_iterations and max_iterations "
                             f">= 1, got {min_iterations}, {max_iterations}")
        if not 0 <= min_weight < 1 or int(refine_iterations) < 0 or int(seed) < 0:
            raise ValueError("min_weight must lie in [0, 1), refine_iterations and seed >= 0; "
                             f"got {min_weight}, {refine_iterations}, {seed}")
        self.threshold_px = float(threshold_px)
        self.max_iterations = int(max_iterations)
        self.min_iterations = int(min_iterations)
        self.min_weight = float(min_weight)
        self.refine_iterations = int(refine_iterations)
        self.seed = int(seed)

    def ransac_options(self) -> dict[str, float | int | bool]:
        """PoseLib's ``RansacOptions`` of this start."""
        return {"max_epipolar_error": self.threshold_px, "max_iterations": self.max_iterations,
                "min_iterations": self.min_iterations,
                "max_prosac_iterations": self.max_iterations, "progressive_sampling": True,
                "seed": self.seed}

    def forward(
        self, c0: Tensor, c1: Tensor, T0: Tensor, T1: Tensor, x0: Tensor, x1: Tensor,
        gamma: Tensor, mask: Tensor, K0: Tensor | None = None, K1: Tensor | None = None,
    ) -> tuple[Tensor, Tensor]:
        """Start F_0 of the head in its working frame.

        Args:
            c0, c1: (B, N, 2) working-frame points (0 at padding).
            T0, T1: (B, 3, 3) frame transforms, c = T x (homogeneous).
            x0, x1: (B, N, 2) pixel points (0 at padding).
            gamma: (B, N) g_init weights in [0, 1], 0 at padding.
            mask: (B, N) bool, True at valid matches.
            K0, K1: (B, 3, 3) intrinsics (required: the search is calibrated).

        Returns:
            Fc: (B, 3, 3) frame F_0 (unit Frobenius); pairs where PoseLib finds fewer than
                5 inliers get the gamma_0-weighted 8-point F instead.
            inliers: (B, N) bool, PoseLib's inliers (all False at fallback pairs).
        """
        if K0 is None or K1 is None:
            raise ValueError("PoseLibStart: K0 and K1 are required (a calibrated search)")
        f64 = torch.float64
        b, n = gamma.shape
        g = gamma.detach().to(f64).cpu().numpy()
        m = (mask != 0).cpu().numpy()
        p0 = x0.detach().to(f64).cpu().numpy()
        p1 = x1.detach().to(f64).cpu().numpy()
        k0 = K0.detach().to(f64).cpu().numpy()
        k1 = K1.detach().to(f64).cpu().numpy()
        Rs = np.tile(np.eye(3), (b, 1, 1))
        ts = np.tile(np.array([1.0, 0.0, 0.0]), (b, 1))
        inliers = np.zeros((b, n), dtype=bool)
        found = np.zeros(b, dtype=bool)
        for i in range(b):
            valid = np.flatnonzero(m[i])
            if valid.size < _MIN_INLIERS:
                continue
            order = valid[np.argsort(-g[i, valid], kind="stable")]
            keep = int((g[i, order] > self.min_weight).sum())
            order = order[:max(keep, min(_MIN_CANDIDATES, order.size))]
            R, t, inl, _ = relative_pose(p0[i, order], p1[i, order], k0[i], k1[i],
                                         self.ransac_options(), self.refine_iterations)
            norm = float(np.linalg.norm(t))
            if inl.sum() < _MIN_INLIERS or not (np.isfinite(R).all() and np.isfinite(norm)
                                                 and norm > 0):
                continue
            Rs[i], ts[i] = R, t / norm
            inliers[i, order[inl]] = True
            found[i] = True
        dev = gamma.device
        E_t = skew(torch.from_numpy(ts).to(dev)) @ torch.from_numpy(Rs).to(dev)
        F_pix = fundamental_from_essential(E_t, K0.detach().to(dev, f64), K1.detach().to(dev, f64))
        t0, t1 = T0.detach().to(f64), T1.detach().to(f64)
        Fc = torch.linalg.inv(t1).mT @ F_pix @ torch.linalg.inv(t0)
        found_t = torch.from_numpy(found).to(dev)
        if not bool(found_t.all()):
            fallback = weighted_eight_point(c0, c1, gamma.detach().to(f64))
            Fc = torch.where(found_t[:, None, None], Fc, fallback)
        Fc = Fc / Fc.flatten(1).norm(dim=1)[:, None, None]
        return Fc, torch.from_numpy(inliers).to(dev)

    def extra_repr(self) -> str:
        return (f"threshold_px={self.threshold_px:g}, max_iterations={self.max_iterations}, "
                f"min_iterations={self.min_iterations}, min_weight={self.min_weight:g}")
