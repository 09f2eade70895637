"""F_0 from PoseLib's 5-point LO-RANSAC, with the learned weights gamma_0 as its PROSAC order.

Why: the weight-guided 8-point search (:class:`twoview.models.GuidedStart`) needs
8 inliers per sample and fits the 7 degrees of freedom of F, so on pairs with many
outliers it sometimes settles on a wrong consensus that the refinement cannot leave. With
the intrinsics known, a calibrated 5-point search fits the 5 degrees of freedom of the pose
and needs 5 inliers per sample. PoseLib's progressive sampling (PROSAC) draws its samples
from the best-ranked matches first; ranked by gamma_0 = g_init(p, tau), the learned
weights steer the search, as in ∇-RANSAC, while PoseLib's scoring and local optimisation
stay classic. The start is not differentiable: it only orders and selects matches.

It returns PoseLib's pose with F_0, so a pose step of the learned estimator's schedule
polishes that pose directly rather than re-deriving it from F_0.
"""

from __future__ import annotations

import numpy as np
import torch
from torch import Tensor, nn

from twoview.errors import UsageError
from twoview.geometry import fundamental_from_essential, skew, weighted_eight_point
from twoview.geometry.poselib_bridge import relative_pose
from twoview.models.frame import HeadFrame, StartFit

__all__ = ["PoseLibStart"]

_MIN_INLIERS = 5


class PoseLibStart(nn.Module):
    """Calibrated PROSAC start ordered by gamma_0 (see the module docstring).

    Args:
        threshold_px: PoseLib's ``max_epipolar_error`` (Sampson distance, pixels), > 0.
        max_iterations: RANSAC iteration cap (>= 1); PROSAC finds good models early, so a
            low cap trades little accuracy for speed.
        min_iterations: RANSAC iteration floor (<= ``max_iterations``).
        min_weight: only matches with gamma_0 > min_weight take part (0: all valid ones).
            Fewer, cleaner candidates make each PoseLib iteration cheaper and let its
            confidence test stop it earlier.
        min_candidates: a pair where fewer matches pass ``min_weight`` keeps this many of
            its best by gamma_0, so a pair the net is unsure about still gets a search
            rather than the 8-point fallback.
        refine_iterations: iterations of PoseLib's final refinement (>= 0).
        seed: PoseLib's RANSAC seed.
    """

    def __init__(
        self, threshold_px: float = 2.0, max_iterations: int = 300, min_iterations: int = 100,
        min_weight: float = 0.5, min_candidates: int = 32, refine_iterations: int = 100,
        seed: int = 0,
    ) -> None:
        super().__init__()
        if not threshold_px > 0:
            raise UsageError(f"threshold_px: must be > 0, got {threshold_px}")
        if not 0 <= int(min_iterations) <= int(max_iterations) or int(max_iterations) < 1:
            raise UsageError("need 0 <= min_iterations <= max_iterations and max_iterations "
                             f">= 1, got {min_iterations}, {max_iterations}")
        if not 0 <= min_weight < 1 or int(refine_iterations) < 0 or int(seed) < 0:
            raise UsageError("min_weight must lie in [0, 1), refine_iterations and seed >= 0; "
                             f"got {min_weight}, {refine_iterations}, {seed}")
        if int(min_candidates) < _MIN_INLIERS:
            raise UsageError(f"min_candidates must be >= {_MIN_INLIERS}, got {min_candidates}")
        self.threshold_px = float(threshold_px)
        self.max_iterations = int(max_iterations)
        self.min_iterations = int(min_iterations)
        self.min_weight = float(min_weight)
        self.min_candidates = int(min_candidates)
        self.refine_iterations = int(refine_iterations)
        self.seed = int(seed)

    def ransac_options(self) -> dict[str, float | int | bool]:
        """PoseLib's ``RansacOptions`` of this start."""
        return {"max_epipolar_error": self.threshold_px, "max_iterations": self.max_iterations,
                "min_iterations": self.min_iterations,
                "max_prosac_iterations": self.max_iterations, "progressive_sampling": True,
                "seed": self.seed}

    def forward(self, frame: HeadFrame, gamma0: Tensor) -> StartFit:
        """F_0 and PoseLib's pose.

        Args:
            frame: the head's batch; K0 and K1 are required (the search is calibrated).
            gamma0: (B, N) g_init weights in [0, 1], 0 at padding.

        Returns:
            ``StartFit(Fc, R, t, has_pose, inliers)``: Fc (B, 3, 3) frame F_0 (unit
            Frobenius) of PoseLib's pose, R (B, 3, 3), t (B, 3) unit, ``has_pose`` (B,) and
            PoseLib's inliers (B, N); a pair where PoseLib finds fewer than 5 inliers gets
            the gamma_0-weighted 8-point F_0, ``has_pose`` False (its R, t are then
            placeholders) and no inliers.
        """
        if frame.K0 is None or frame.K1 is None:
            raise UsageError("PoseLibStart: K0 and K1 are required (a calibrated search)")
        f64 = torch.float64
        b, n = gamma0.shape
        g = gamma0.detach().to(f64).cpu().numpy()
        m = frame.mask.cpu().numpy()
        p0, p1 = frame.x0.detach().cpu().numpy(), frame.x1.detach().cpu().numpy()
        k0, k1 = frame.K0.detach().cpu().numpy(), frame.K1.detach().cpu().numpy()
        Rs = np.tile(np.eye(3), (b, 1, 1))
        ts = np.tile(np.array([1.0, 0.0, 0.0]), (b, 1))
        found = np.zeros(b, dtype=bool)
        inliers = np.zeros((b, n), dtype=bool)
        for i in range(b):
            valid = np.flatnonzero(m[i])
            if valid.size < _MIN_INLIERS:
                continue
            order = valid[np.argsort(-g[i, valid], kind="stable")]
            keep = int((g[i, order] > self.min_weight).sum())
            order = order[:max(keep, min(self.min_candidates, order.size))]
            R, t, inl, _ = relative_pose(p0[i, order], p1[i, order], k0[i], k1[i],
                                         self.ransac_options(), self.refine_iterations)
            norm = float(np.linalg.norm(t))
            if inl.sum() < _MIN_INLIERS or not (np.isfinite(R).all() and np.isfinite(norm)
                                                 and norm > 0):
                continue
            Rs[i], ts[i] = R, t / norm
            inliers[i, order[inl]] = True
            found[i] = True
        dev = gamma0.device
        R_t, t_t = torch.from_numpy(Rs).to(dev), torch.from_numpy(ts).to(dev)
        Fc = frame.to_frame(fundamental_from_essential(skew(t_t) @ R_t, frame.K0.detach(),
                                                      frame.K1.detach())).detach()
        found_t = torch.from_numpy(found).to(dev)
        if not bool(found_t.all()):
            fallback = weighted_eight_point(frame.c0, frame.c1, gamma0.detach().to(f64))
            Fc = torch.where(found_t[:, None, None], Fc, fallback)
        Fc = Fc / Fc.flatten(1).norm(dim=1)[:, None, None]
        return StartFit(Fc, R_t, t_t, found_t, torch.from_numpy(inliers).to(dev))

    def extra_repr(self) -> str:
        return (f"threshold_px={self.threshold_px:g}, max_iterations={self.max_iterations}, "
                f"min_iterations={self.min_iterations}, min_weight={self.min_weight:g}, "
                f"min_candidates={self.min_candidates}")
