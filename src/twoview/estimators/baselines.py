"""Learned baselines in the estimator slot: ``dfe`` and ``gradransac``.

* ``dfe``: a trained :class:`twoview.models.baselines.DFEHead` run by
  :class:`~twoview.estimators.heads.ForwardHeadEstimator` (any head with the GeometryHead
  forward contract); the pose comes from the final F_M, the final softmax weights
  times the number of valid matches (mean 1) voting above ``inlier_threshold``.
* ``gradransac``: the importance scorer of a trained
  :class:`twoview.models.baselines.GradRansacHead`, then MAGSAC++ at inference, as in
  ∇-RANSAC. The matches are sorted by descending importance logit and passed to
  ``cv2.findEssentialMat`` on pixels with both K (threshold in pixels, like ``magsac_px``)
  through ``cv2.UsacParams`` with the PROSAC sampler (``sampler="prosac"``: minimal samples
  are drawn progressively from the top of that ordering), MAGSAC++ scoring and sigma-
  consensus local optimisation; ``sampler="uniform"`` gives plain ``cv2.USAC_MAGSAC`` on
  the sorted matches. The pose is ``cv2.recoverPose`` on the MAGSAC++ inliers.

Both load the head of a ``GeometryHeadModule`` checkpoint (``build(name, ckpt=PATH)``, read by
:func:`twoview.estimators.checkpoints.head_from_checkpoint`) or take a module directly
(``build(name, head=module)``).
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import cv2
import numpy as np
import torch
from torch import nn

from twoview.estimators.base import Estimator, EstimatorResult, register
from twoview.estimators.checkpoints import head_from_checkpoint
from twoview.estimators.heads import ForwardHeadEstimator
from twoview.estimators.opencv import (
    essential_to_fundamental,
    normalize_by_intrinsics,
    recover_pose_best,
)

__all__ = ["GradRansacEstimator", "build_dfe", "build_gradransac", "load_head"]

SAMPLERS = ("prosac", "uniform")


def load_head(name: str, ckpt: str | Path | None, head: nn.Module | None,
              device: str | torch.device) -> tuple[nn.Module, dict[str, Any]]:
    """The head of a GeometryHeadModule checkpoint (or ``head`` itself) and its hparams.

    Raises:
        ValueError: if neither or both of ``ckpt`` and ``head`` are given, or ``ckpt`` is
            not a readable head checkpoint (the message names it).
        FileNotFoundError: if ``ckpt`` does not exist (the message names it).
    """
    if (ckpt is None) == (head is None):
        raise ValueError(f"build({name!r}, ...): pass exactly one of ckpt=PATH or head=module")
    if head is not None:
        return head, {}
    return head_from_checkpoint(ckpt, device=device)


class _SoftmaxVoteHead(nn.Module):
    """Wraps a DFE head so its weights are rescaled to mean 1 (votes use a 0.5 threshold)."""

    def __init__(self, head: nn.Module) -> None:
        super().__init__()
        self.head = head

    def forward(self, x0, x1, tau, mask, K0=None, K1=None, *,  # noqa: ANN001
                tau_schema: Any = None) -> dict[str, Any]:
        out = dict(self.head(x0, x1, tau, mask, K0, K1, tau_schema=tau_schema))
        n = (mask != 0).sum(-1, keepdim=True).clamp_min(1)
        out["weights"] = [w * n.to(w.dtype) for w in out["weights"]]
        return out


@register("dfe")
def build_dfe(
    ckpt: str | Path | None = None, head: nn.Module | None = None,
    device: str | torch.device = "cpu", inlier_threshold: float = 0.5,
    polish_iterations: int = 0,
) -> ForwardHeadEstimator:
    """Registry factory: ``build("dfe", ckpt=PATH)`` or ``build("dfe", head=module)``.

    ``inliers`` of the results are the final DFE weights times the number of valid matches
    (mean 1); matches above ``inlier_threshold`` vote in the cheirality check. DFE's own
    pipeline has no pose polish, so it is off by default; ``polish_iterations=10`` gives
    the learned estimator's final stage for a like-for-like comparison.

    Raises:
        ValueError: if neither or both of ``ckpt`` and ``head`` are given.
        FileNotFoundError: if ``ckpt`` does not exist.
    """
    net, _ = load_head("dfe", ckpt, head, device)
    est = ForwardHeadEstimator(_SoftmaxVoteHead(net), inlier_threshold=inlier_threshold,
                               polish_iterations=polish_iterations)
    est.name = "dfe"
    if ckpt is not None:
        est.checkpoint = str(ckpt)
    return est


class GradRansacEstimator(Estimator):
    """∇-RANSAC inference: importance-ordered MAGSAC++ (see the module docstring).

    ``inliers`` is the MAGSAC++/cheirality inlier mask in the input order; ``info`` holds
    ``num_inliers`` and ``sampler``.

    Args:
        head: a GradRansacHead (anything with ``logits(x0, x1, tau, mask) -> (B, N)``).
        device: device the scorer runs on.
        threshold_px: MAGSAC++ threshold in pixels.
        prob: confidence.
        max_iters: iteration cap of the USAC loop.
        sampler: "prosac" (ordered sampling) or "uniform".
    """

    name = "gradransac"
    min_matches = 8
    reported = ("threshold_px", "sampler")

    def __init__(
        self, head: nn.Module, device: str | torch.device = "cpu", threshold_px: float = 1.0,
        prob: float = 0.99999, max_iters: int = 10000, sampler: str = "prosac",
    ) -> None:
        if sampler not in SAMPLERS:
            raise ValueError(f"sampler must be one of {SAMPLERS}, got {sampler!r}")
        if not threshold_px > 0 or not 0 < prob < 1:
            raise ValueError(f"threshold_px > 0 and 0 < prob < 1 required, got "
                             f"{threshold_px}, {prob}")
        self.device = torch.device(device)
        self.head = head.to(self.device)
        self.threshold_px = float(threshold_px)
        self.prob = float(prob)
        self.max_iters = int(max_iters)
        self.sampler = sampler

    def _params(self) -> cv2.UsacParams:
        p = cv2.UsacParams()
        p.threshold = self.threshold_px
        p.confidence = self.prob
        p.maxIterations = self.max_iters
        p.sampler = cv2.SAMPLING_PROSAC
        p.score = cv2.SCORE_METHOD_MAGSAC
        p.loMethod = cv2.LOCAL_OPTIM_SIGMA
        p.loIterations = 10
        p.loSampleSize = 50
        p.isParallel = False
        return p

    def order(self, x0: np.ndarray, x1: np.ndarray, tau: np.ndarray) -> np.ndarray:
        """(N,) indices of the matches by descending importance logit (stable on ties)."""
        was_training = self.head.training
        self.head.eval()
        try:
            with torch.no_grad():
                logit = self.head.logits(
                    torch.from_numpy(x0)[None].to(self.device),
                    torch.from_numpy(x1)[None].to(self.device),
                    torch.from_numpy(tau)[None].to(self.device),
                    torch.ones(1, x0.shape[0], dtype=torch.bool, device=self.device),
                )[0]
        finally:
            self.head.train(was_training)
        return np.argsort(-logit.cpu().numpy(), kind="stable")

    def _estimate(
        self, x0: np.ndarray, x1: np.ndarray, K0: np.ndarray, K1: np.ndarray,
        tau: np.ndarray | None,
    ) -> EstimatorResult:
        if tau is None:
            raise ValueError("gradransac: the importance scorer needs tau (N, 4) side features")
        idx = self.order(x0, x1, tau)
        s0, s1 = np.ascontiguousarray(x0[idx]), np.ascontiguousarray(x1[idx])
        if self.sampler == "prosac":
            E, mask = cv2.findEssentialMat(s0, s1, K0, K1, None, None, self._params())
        else:
            E, mask = cv2.findEssentialMat(s0, s1, K0, None, K1, None, method=cv2.USAC_MAGSAC,
                                           prob=self.prob, threshold=self.threshold_px)
        k0, k1 = normalize_by_intrinsics(s0, K0), normalize_by_intrinsics(s1, K1)
        R, t, E_best, inl_sorted, n_inl = recover_pose_best(E, k0, k1, mask)
        inl = np.zeros(x0.shape[0], dtype=bool)
        inl[idx] = inl_sorted
        info: dict[str, Any] = {"num_inliers": n_inl, "sampler": self.sampler}
        return EstimatorResult(R=R, t=t, E=E_best, F=essential_to_fundamental(E_best, K0, K1),
                               inliers=inl, success=True, info=info)


@register("gradransac")
def build_gradransac(
    ckpt: str | Path | None = None, head: nn.Module | None = None,
    device: str | torch.device = "cpu", threshold_px: float = 1.0, prob: float = 0.99999,
    max_iters: int = 10000, sampler: str = "prosac",
) -> GradRansacEstimator:
    """Registry factory: ``build("gradransac", ckpt=PATH)`` or ``(..., head=module)``.

    Raises:
        ValueError: if neither or both of ``ckpt`` and ``head`` are given.
        FileNotFoundError: if ``ckpt`` does not exist.
    """
    net, _ = load_head("gradransac", ckpt, head, device)
    est = GradRansacEstimator(net, device=device, threshold_px=threshold_px, prob=prob,
                              max_iters=max_iters, sampler=sampler)
    if ckpt is not None:
        est.checkpoint = str(ckpt)
    return est
