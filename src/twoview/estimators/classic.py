"""Classic (network-free) estimators: the normalised 8-point LSQ and classic IHLS.

Both estimate the pixel-frame fundamental matrix F on Hartley-normalised points, convert it
to E = K1^T F K0 and pick the pose with a cheirality vote (``pose_from_essential``), as the
official IHLS evaluation does (no RANSAC after the solver).
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import cv2
import numpy as np
import torch
from torch import Tensor

from twoview.errors import UsageError
from twoview.estimators.base import Estimator, EstimatorFailure, EstimatorResult, register
from twoview.estimators.opencv import normalize_by_intrinsics
from twoview.geometry import (
    design_matrix,
    essential_from_fundamental,
    normalize_points,
    pose_from_essential,
    project_rank2,
    sampson_distance,
    weighted_eight_point,
)
from twoview.ops import EpipolarRows, ihls_solve, robust_weights

__all__ = ["IHLSEstimator", "LSQEstimator", "fundamental_to_pose"]

_F64 = torch.float64
INITS = ("lsq", "magsac", "gnc")


def fundamental_to_pose(
    F: np.ndarray, x0: np.ndarray, x1: np.ndarray, K0: np.ndarray, K1: np.ndarray,
    vote_px: float | None = None, min_votes: int = 5,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Pose from a pixel-frame F: E = K1^T F K0, then the cheirality vote.

    Args:
        F: (3, 3) fundamental matrix, x1^T F x0 = 0 in pixels.
        x0, x1: (N, 2) pixel coordinates.
        K0, K1: (3, 3) intrinsics.
        vote_px: when set, only matches with a Sampson distance below this many pixels vote
            (all matches when fewer than ``min_votes`` qualify); None lets every match vote.
        min_votes: minimum number of voters before falling back to all matches.

    Returns:
        R (3, 3), t (3,) unit, E (3, 3) unit Frobenius norm, all float64.
    """
    Ft = torch.from_numpy(F)[None]
    x0t, x1t = torch.from_numpy(x0)[None], torch.from_numpy(x1)[None]
    E = essential_from_fundamental(Ft, torch.from_numpy(K0)[None], torch.from_numpy(K1)[None])
    E = E / E.norm().clamp_min(1e-300)
    vote = None
    if vote_px is not None:
        vote = sampson_distance(x0t, x1t, Ft) < vote_px
        if int(vote.sum()) < min_votes:
            vote = None
    k0 = torch.from_numpy(normalize_by_intrinsics(x0, K0))[None]
    k1 = torch.from_numpy(normalize_by_intrinsics(x1, K1))[None]
    R, t = pose_from_essential(E, k0, k1, vote)
    return R[0].numpy(), t[0].numpy(), E[0].numpy()


def _unit(F: Tensor) -> Tensor:
    return F / F.norm(dim=(-2, -1), keepdim=True).clamp_min(1e-300)


@register("lsq")
class LSQEstimator(Estimator):
    """Plain normalised 8-point least squares on all matches (no robustness).

    ``weighted_eight_point`` with unit weights -> E = K1^T F K0 -> ``pose_from_essential``
    with every match voting. ``inliers`` is None (every match is used).
    """

    name = "lsq"
    min_matches = 8

    def _estimate(
        self, x0: np.ndarray, x1: np.ndarray, K0: np.ndarray, K1: np.ndarray,
        tau: np.ndarray | None,
    ) -> EstimatorResult:
        F = weighted_eight_point(torch.from_numpy(x0)[None], torch.from_numpy(x1)[None])
        F = F[0].numpy()
        R, t, E = fundamental_to_pose(F, x0, x1, K0, K1)
        return EstimatorResult(R=R, t=t, F=F, E=E, success=True)


@register("ihls")
class IHLSEstimator(Estimator):
    """Classic IHLS (no network): robust homogeneous LSQ with p = 0.5, eps = 1e-6.

    Minimises sum_n ((A f)_n^2 + eps)^(p/2), ||f|| = 1, with ``A`` the design matrix of the
    Hartley-normalised points (all matches, unit weights), then F = T1^T Pi_2(f) T0 in
    pixels, E = K1^T F K0 and a cheirality vote. Started from plain least squares IHLS
    fails with many outliers (the objective is non-convex); ``init`` selects the start:

    * ``"lsq"``: the least-squares solution (the solver's default start).
    * ``"magsac"``: the pixel-space ``cv2.findFundamentalMat(USAC_MAGSAC)`` F, mapped to
      the normalised frame (T1^-T F T0^-1); IHLS then runs over all matches. F rather than
      E is the natural start because IHLS estimates F. Falls back to ``"lsq"`` when
      MAGSAC returns nothing or raises (``info["init_used"]`` says which start was used).
    * ``"gnc"``: eps-continuation (graduated non-convexity). Start from least squares with
      a large eps, where the objective is nearly quadratic, and decrease eps through
      ``eps_schedule`` (values > eps, then eps), warm-starting every stage from the last.

    The default ``init="magsac"`` was chosen on the ``val`` split, not on the test splits.

    Args:
        p: robustness exponent in (0, 2].
        eps: final smoothing, in the units of the normalised residual (A f)^2.
        init: "lsq", "magsac" or "gnc".
        eps_schedule: continuation values for ``init="gnc"``; entries <= eps are dropped
            and eps is appended.
        max_iters: maximum IHLS iterations per stage (100, as in the official classic code).
        tol: relative KKT tolerance of the solver.
        magsac_threshold_px: findFundamentalMat threshold for ``init="magsac"`` (pixels;
            0.75, chosen on the validation stream: conf/protocol/ihls.json).
        magsac_prob: findFundamentalMat confidence for ``init="magsac"``.
        vote_px: Sampson-distance bound (pixels, under the final F) for the matches that
            vote in the cheirality check; None (default, as the official evaluation) lets
            all matches vote.

    ``inliers`` are the final IRLS weights ((r^2 + eps) / eps)^((p - 2) / 2) in (0, 1].
    """

    name = "ihls"
    min_matches = 8
    reported = ("init", "magsac_threshold_px")

    def __init__(
        self,
        p: float = 0.5,
        eps: float = 1e-6,
        init: str = "magsac",
        eps_schedule: Sequence[float] = (1e-1, 1e-2, 1e-3, 1e-4, 1e-5, 1e-6),
        max_iters: int = 100,
        tol: float = 1e-8,
        magsac_threshold_px: float = 0.75,
        magsac_prob: float = 0.99999,
        vote_px: float | None = None,
    ) -> None:
        if init not in INITS:
            raise UsageError(f"init must be one of {', '.join(INITS)}; got {init!r}")
        if not 0 < p <= 2:
            raise UsageError(f"p must lie in (0, 2], got {p}")
        if not eps > 0:
            raise UsageError(f"eps must be > 0, got {eps}")
        self.p = float(p)
        self.eps = float(eps)
        self.init = init
        self.eps_schedule = tuple(float(e) for e in eps_schedule)
        self.max_iters = int(max_iters)
        self.tol = float(tol)
        self.magsac_threshold_px = float(magsac_threshold_px)
        self.magsac_prob = float(magsac_prob)
        self.vote_px = None if vote_px is None else float(vote_px)

    def stages(self) -> list[float]:
        """The eps values IHLS is run with, in order (one entry unless init="gnc")."""
        if self.init != "gnc":
            return [self.eps]
        return sorted({e for e in self.eps_schedule if e > self.eps}, reverse=True) + [self.eps]

    def _magsac_start(self, x0: np.ndarray, x1: np.ndarray) -> np.ndarray | None:
        try:
            F, _ = cv2.findFundamentalMat(
                x0, x1, cv2.USAC_MAGSAC, self.magsac_threshold_px, self.magsac_prob, 1000
            )
        except cv2.error:
            return None
        if F is None or F.shape != (3, 3) or not np.isfinite(F).all():
            return None
        return F

    def _estimate(
        self, x0: np.ndarray, x1: np.ndarray, K0: np.ndarray, K1: np.ndarray,
        tau: np.ndarray | None,
    ) -> EstimatorResult:
        x0n, T0 = normalize_points(torch.from_numpy(x0)[None])
        x1n, T1 = normalize_points(torch.from_numpy(x1)[None])
        A = design_matrix(x0n, x1n)  # (1, N, 9) float64
        f: Tensor | None = None
        init_used = "lsq" if self.init == "gnc" else self.init
        if self.init == "magsac":
            F0 = self._magsac_start(x0, x1)
            if F0 is None:
                init_used = "lsq"
            else:
                Fn0 = torch.linalg.solve(T1.mT, torch.from_numpy(F0)[None]) @ torch.linalg.inv(T0)
                f = _unit(Fn0).flatten(-2)
        iterations = 0
        res = None
        rows = EpipolarRows(x0n, x1n)  # the rows of A, Gamma from Kronecker factor tables
        for eps in self.stages():
            res = ihls_solve(rows, self.p, eps, f, max_iters=self.max_iters, tol=self.tol)
            f = res.f
            iterations += int(res.iterations[0])
        assert res is not None and f is not None
        if not bool(torch.isfinite(f).all()):
            raise EstimatorFailure("IHLS returned a non-finite solution")
        weights = robust_weights(
            torch.einsum("bnd,bd->bn", A, f),
            torch.full((1,), self.p, dtype=_F64), torch.full((1,), self.eps, dtype=_F64),
        )[0].numpy()
        Fn = project_rank2(f.unflatten(-1, (3, 3)))
        F = _unit(T1.mT @ Fn @ T0)[0].numpy()
        R, t, E = fundamental_to_pose(F, x0, x1, K0, K1, vote_px=self.vote_px)
        info: dict[str, Any] = {
            "init": self.init,
            "init_used": init_used,
            "iterations": iterations,
            "converged": bool(res.converged[0]),
            "degenerate": bool(res.degenerate[0]),
            "kkt_residual": float(res.kkt_residual[0]),
        }
        return EstimatorResult(R=R, t=t, F=F, E=E, inliers=weights, success=True, info=info)
