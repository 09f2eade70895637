"""Supervision of the geometry head: the two-view geometry loss L_twg of the IHLS paper.

L_twg(F) = angle(t, t_gt) + lambda_rot * angle(R, R_gt) + lambda_epi * L_epi(F), averaged over
the M+1 estimates F_0..F_M and over the valid pairs of the batch (paper, Sec. III "Supervision").
(R, t) is recovered from E = K1^T F K0 with a cheirality vote on the ground-truth matches;
L_epi is the per-pair mean of the clamped squared Sampson distance of the ground-truth
matches, in pixels^2.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import Any

import torch
from torch import Tensor, nn

from twoview.errors import UsageError
from twoview.geometry import (
    essential_from_fundamental,
    fundamental_from_essential,
    normalize_keypoints,
    pose_from_essential,
    sampson_distance,
    skew,
)

__all__ = ["TwoViewLoss", "rotation_angle", "vector_angle"]

_TINY = 1e-30


def _safe_norm(x: Tensor) -> Tensor:
    """Euclidean norm over the last dim with a zero (not NaN) gradient at 0."""
    return (x * x).sum(-1).clamp_min(_TINY).sqrt()


def vector_angle(a: Tensor, b: Tensor) -> Tensor:
    """Angle between vectors, atan2(|a x b|, a . b), in radians in [0, pi].

    Accurate for all angles (no arccos), with finite gradients everywhere, including at 0
    and pi where |a x b| = 0 (the gradient of the norm is set to 0 there).

    Args:
        a: (B, 3) vectors (any scale).
        b: (B, 3) vectors (any scale).

    Returns:
        (B,) angles.
    """
    return torch.atan2(_safe_norm(torch.linalg.cross(a, b)), (a * b).sum(-1))


def rotation_angle(R: Tensor, R_gt: Tensor) -> Tensor:
    """Geodesic angle of R_gt^T R, atan2(|vee(Q - Q^T)| / 2, (tr Q - 1) / 2), in [0, pi].

    Same value as arccos((tr(R_gt^T R) - 1) / 2) but with finite gradients at 0 and pi.

    Args:
        R: (B, 3, 3) rotations.
        R_gt: (B, 3, 3) rotations.

    Returns:
        (B,) angles in radians.
    """
    Q = R_gt.mT @ R
    skew_part = torch.stack(
        [Q[:, 2, 1] - Q[:, 1, 2], Q[:, 0, 2] - Q[:, 2, 0], Q[:, 1, 0] - Q[:, 0, 1]], dim=-1
    )
    cos = (Q.diagonal(dim1=-2, dim2=-1).sum(-1) - 1.0) * 0.5
    return torch.atan2(0.5 * _safe_norm(skew_part), cos)


class TwoViewLoss(nn.Module):
    """Pose + epipolar loss over the estimates of :class:`~twoview.models.GeometryHead`.

    Per pair and estimate F (pixels):

    * pose: E = K1^T F K0, (R, t) = pose_from_essential(E, K^-1 x_gt) (cheirality vote on the
      ground-truth matches); L_pose = angle(t, t_gt) + lambda_rot * angle(R, R_gt) in radians.
      The sign of t is fixed by cheirality, so the plain angle in [0, pi] is used (not the
      metric's min(theta, pi - theta));
    * epipolar: L_epi = mean_v min(d_v^2, epi_clamp^2) with d_v the Sampson distance of the
      ground-truth match v under F, in pixels (so L_epi is in pixels^2);
    * L_twg = L_pose + lambda_epi * L_epi.

    The total is the mean of L_twg over the M+1 estimates and the good pairs. A pair is bad
    when ``valid`` is False (e.g. the head's ``converged``), when any of its estimates is
    non-finite, or when any of its losses is non-finite. Bad pairs are replaced by the
    ground truth *before* the loss is evaluated (``torch.where`` on the inputs), so neither
    their value nor their gradient can be NaN, and they contribute exactly 0. If every pair
    is bad the total is a graph-connected 0.

    With ``lambda_cls > 0`` (not in the paper; on by default, ``lambda_cls=1`` as in the
    default job, conf/loss/twg.yaml) a binary cross-entropy pulls every weight vector
    gamma_m towards the ground-truth inlier label of each match, a Sampson distance under
    the ground-truth F below ``cls_threshold_px`` (computed from K and T_0to1, so any
    dataset works). It lets the weights learn within a short CPU run; ``lambda_cls=0`` is
    the paper's loss (its rows, conf/experiment/base/*_train.yaml, set 0). The term needs
    the ``weights`` argument of :meth:`forward`.

    Args:
        lambda_rot: weight of the rotation angle.
        lambda_epi: weight of the epipolar term (paper: 1e-3, with L_epi in pixels^2).
        epi_clamp: per-match clamp on the Sampson distance, pixels.
        lambda_cls: weight of the auxiliary inlier classification term (0 = off, the
            paper's loss).
        cls_threshold_px: inlier threshold of that term, pixels.
    """

    def __init__(
        self, lambda_rot: float = 10.0, lambda_epi: float = 1e-3, epi_clamp: float = 50.0,
        lambda_cls: float = 1.0, cls_threshold_px: float = 3.0,
    ) -> None:
        super().__init__()
        if lambda_rot < 0 or lambda_epi < 0:
            raise UsageError(
                f"lambda_rot, lambda_epi: must be >= 0, got {lambda_rot}, {lambda_epi}"
            )
        if not epi_clamp > 0:
            raise UsageError(f"epi_clamp: must be > 0, got {epi_clamp}")
        if lambda_cls < 0 or not cls_threshold_px > 0:
            raise UsageError(f"lambda_cls >= 0 and cls_threshold_px > 0 required, got "
                             f"{lambda_cls}, {cls_threshold_px}")
        self.lambda_rot = float(lambda_rot)
        self.lambda_epi = float(lambda_epi)
        self.epi_clamp = float(epi_clamp)
        self.lambda_cls = float(lambda_cls)
        self.cls_threshold_px = float(cls_threshold_px)

    def classification(
        self, weights: Sequence[Tensor], batch: Mapping[str, Any], F_gt: Tensor
    ) -> Tensor:
        """Mean BCE of the weights against ground-truth inlier labels, scalar float64.

        Args:
            weights: M+1 (B, N) weights in (0, 1).
            batch: with ``x0``, ``x1`` (B, N, 2) pixels and ``mask`` (B, N).
            F_gt: (B, 3, 3) ground-truth fundamental matrices.
        """
        x0 = batch["x0"].to(F_gt)
        x1 = batch["x1"].to(F_gt)
        mask = batch["mask"].to(F_gt.device) != 0
        with torch.no_grad():
            label = (sampson_distance(x0, x1, F_gt) < self.cls_threshold_px).to(F_gt.dtype)
        n = mask.sum().clamp_min(1)
        losses = []
        for gamma in weights:
            g = gamma.to(F_gt.dtype).clamp(1e-6, 1 - 1e-6)
            bce = -(label * torch.log(g) + (1 - label) * torch.log1p(-g))
            losses.append(torch.where(mask, bce, torch.zeros_like(bce)).sum() / n)
        return torch.stack(losses).mean()

    def _check(self, F_list: Sequence[Tensor], batch: Mapping[str, Any], valid: Tensor | None):
        if len(F_list) == 0:
            raise ValueError("F_list: expected at least one (B, 3, 3) estimate")
        b = F_list[0].shape[0] if F_list[0].ndim == 3 else -1
        for m, F in enumerate(F_list):
            if not isinstance(F, Tensor) or tuple(F.shape) != (b, 3, 3):
                raise ValueError(f"F_list[{m}]: expected shape (B, 3, 3), got {tuple(F.shape)}")
        for key in ("K0", "K1", "T_0to1", "x0_gt", "x1_gt"):
            if key not in batch:
                raise ValueError(f"batch: missing key {key!r}")
        shapes = {"K0": (b, 3, 3), "K1": (b, 3, 3), "T_0to1": (b, 4, 4)}
        for key, shape in shapes.items():
            if tuple(batch[key].shape) != shape:
                raise ValueError(f"batch[{key!r}]: expected {shape}, got {tuple(batch[key].shape)}")
        for key in ("x0_gt", "x1_gt"):
            x = batch[key]
            if (
                x.ndim != 3
                or x.shape[0] != b
                or x.shape[-1] != 2
                or x.shape != batch["x0_gt"].shape
            ):
                raise ValueError(f"batch[{key!r}]: expected (B, V, 2), got {tuple(x.shape)}")
        if valid is not None and tuple(valid.shape) != (b,):
            raise ValueError(f"valid: expected shape ({b},), got {tuple(valid.shape)}")

    def _terms(self, F: Tensor, gt: dict[str, Tensor]) -> tuple[Tensor, Tensor, Tensor]:
        """(B,) translation angle, rotation angle and L_epi of one estimate, float64."""
        E = essential_from_fundamental(F, gt["K0"], gt["K1"])
        R, t = pose_from_essential(E, gt["x0n"], gt["x1n"])
        ang_t = vector_angle(t, gt["t"])
        ang_r = rotation_angle(R, gt["R"])
        d2 = sampson_distance(gt["x0"], gt["x1"], F, squared=True)
        epi = d2.clamp_max(self.epi_clamp**2).mean(-1)
        return ang_t, ang_r, epi

    def forward(
        self, F_list: Sequence[Tensor], batch: Mapping[str, Any], valid: Tensor | None = None,
        weights: Sequence[Tensor] | None = None,
    ) -> tuple[Tensor, dict[str, Tensor]]:
        """Evaluate the loss.

        Args:
            F_list: M+1 (B, 3, 3) fundamental matrices in pixels (any scale and sign).
            batch: mapping with ``K0``, ``K1`` (B, 3, 3), ``T_0to1`` (B, 4, 4, X1 = R X0 + t),
                ``x0_gt``, ``x1_gt`` (B, V, 2) noise-free ground-truth matches in pixels.
            valid: optional (B,) bool, pairs allowed into the loss (e.g. the head's
                ``converged``); all True when None.
            weights: the head's M+1 (B, N) weights; needed only when ``lambda_cls > 0``
                (then ``batch`` also needs ``x0``, ``x1``, ``mask``).

        Returns:
            total: scalar, mean of L_twg over the estimates and the good pairs (dtype of F).
            logs: detached scalars ``loss/total``, ``loss/pose``, ``loss/epi`` (unweighted,
            px^2), ``loss/trans`` and ``loss/rot`` (radians), ``loss/twg_m{m}`` per
            estimate (means over good pairs), ``n_bad_pairs`` and ``frac_converged`` (fraction
            of pairs with ``valid`` True).
        """
        self._check(F_list, batch, valid)
        f64 = torch.float64
        device = F_list[0].device
        b = F_list[0].shape[0]
        T = batch["T_0to1"].to(device=device, dtype=f64)
        gt = {
            "K0": batch["K0"].to(device=device, dtype=f64),
            "K1": batch["K1"].to(device=device, dtype=f64),
            "x0": batch["x0_gt"].to(device=device, dtype=f64),
            "x1": batch["x1_gt"].to(device=device, dtype=f64),
            "R": T[:, :3, :3],
            "t": T[:, :3, 3],
        }
        gt["x0n"] = normalize_keypoints(gt["x0"], gt["K0"])
        gt["x1n"] = normalize_keypoints(gt["x1"], gt["K1"])
        # Stand-in for bad pairs: the ground truth itself (finite loss and gradient).
        F_gt = fundamental_from_essential(skew(gt["t"]) @ gt["R"], gt["K0"], gt["K1"])

        Fs = [F.to(f64) for F in F_list]
        flag = torch.ones(b, dtype=torch.bool, device=device) if valid is None else valid != 0
        good = flag.to(device).clone()
        for F in Fs:
            good &= torch.isfinite(F).flatten(-2).all(-1)
        for _ in range(2):  # a second pass only if a finite F gave a non-finite loss
            terms = []
            for F in Fs:
                F_safe = torch.where(good[:, None, None], F, F_gt)
                terms.append(torch.stack(self._terms(F_safe, gt), dim=-1))  # (B, 3)
            terms_t = torch.stack(terms, dim=1)  # (B, M+1, 3)
            finite = torch.isfinite(terms_t).flatten(1).all(-1)
            if bool((finite | ~good).all()):
                break
            good &= finite
        else:
            good &= finite
            terms_t = torch.where(good[:, None, None], terms_t, torch.zeros_like(terms_t))

        ang_t, ang_r, epi = terms_t.unbind(-1)  # (B, M+1)
        pose = ang_t + self.lambda_rot * ang_r
        twg = pose + self.lambda_epi * epi
        n_good = good.sum()
        denom = n_good.clamp_min(1).to(f64)

        def pair_mean(x: Tensor) -> Tensor:  # (B, M+1) -> (M+1,), bad pairs count 0
            return torch.where(good[:, None], x, torch.zeros_like(x)).sum(0) / denom

        per_m = pair_mean(twg)
        total = per_m.mean()
        logs = {
            "loss/total": total.detach(),
            "loss/pose": pair_mean(pose).mean().detach(),
            "loss/epi": pair_mean(epi).mean().detach(),
            "loss/trans": pair_mean(ang_t).mean().detach(),
            "loss/rot": pair_mean(ang_r).mean().detach(),
            "n_bad_pairs": (b - n_good).to(f64).detach(),
            "frac_converged": flag.to(f64).mean().detach(),
        }
        for m in range(len(Fs)):
            logs[f"loss/twg_m{m}"] = per_m[m].detach()
        total = self.add_classification(total, logs, weights, batch, F_gt)
        return total.to(F_list[0].dtype), logs

    def add_classification(
        self, total: Tensor, logs: dict[str, Tensor], weights: Sequence[Tensor] | None,
        batch: Mapping[str, Any], F_gt: Tensor,
    ) -> Tensor:
        """total + lambda_cls * BCE when enabled (updates ``logs``); total unchanged if not."""
        if self.lambda_cls <= 0:
            return total
        if weights is None:
            raise ValueError("weights: required when lambda_cls > 0")
        cls = self.classification(weights, batch, F_gt)
        total = total + self.lambda_cls * cls
        logs["loss/cls"] = cls.detach()
        logs["loss/total"] = total.detach()
        return total
