"""The learned estimator: a trained :class:`twoview.models.GeometryHead` and a test-time schedule.

Per pair, g_init and the start run once; then each step of ``schedule`` re-weights the
matches with g_ref from the current estimate and fits:

* ``"ihls"``: F = IHLS on the re-weighted epipolar rows (the head's training step);
* ``"pose"``: (R, t) = the weighted, Cauchy-robust Levenberg-Marquardt polish of the pose on
  the pixel Sampson error (:func:`twoview.geometry.refine_pose`), from the current pose.

An estimate is a pixel F or a pose (R, t). A pose step starts from the current pose: the
start's own (PoseLib returns one) or the last pose step's; after an ``ihls`` step, the pose
of its F by the weighted cheirality vote. The result is the last estimate, with ``R, t`` by
that vote when it is an F. The paper's pipeline is ``start="eight_point"`` with
``schedule=["ihls"] * M``; ``schedule=[]`` returns the start's estimate.

``guard_px`` keeps the learned estimator from ending below the classic search inside it:
where the start gave a pose, the result is the start's pose whenever that pose scores
better on all matches than the learned one, by the MSAC score (the Sampson distance in
pixels, squared and truncated at ``guard_px``, summed over the valid matches) that a robust
search itself maximises. It reads no weight, so weights learned on another outlier model
cannot make a pose win that the matches do not support.

A pair with 5 to 7 valid matches, too few for the head's fits, gets the start's pose where
the start found one (``info["start_only"]``) and fails otherwise, as a pair under 5 does.

Fixed inside (not knobs): pairs run :attr:`~HeadEstimator.chunk_pairs` at a time; the
cheirality vote falls back to all valid matches where fewer than 5 weights exceed
``inlier_threshold``; the polish's damping is :func:`~twoview.geometry.refine_pose`'s
default.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import Any

import torch
from torch import Tensor, nn

from twoview.errors import UsageError
from twoview.estimators.base import register
from twoview.estimators.checkpoints import head_from_checkpoint
from twoview.estimators.heads import HeadEstimator, pose_of_estimate
from twoview.geometry import fundamental_from_essential, refine_pose, sampson_distance, skew
from twoview.models import STARTS, GeometryHead, build_start

__all__ = ["DEFAULT_SCHEDULE", "STEPS", "LearnedEstimator"]

STEPS = ("ihls", "pose")
DEFAULT_SCHEDULE = ("ihls", "pose", "pose", "pose", "pose")
"""The schedule of ``conf/estimator/learned.yaml`` (chosen on validation, see its record)."""


@register("learned")
class LearnedEstimator(HeadEstimator):
    """A trained GeometryHead with a start and a schedule of fits (see the module docstring).

    ``inliers`` of a result are the weights of its last step (gamma_0 for an empty
    schedule); ``info["converged"]`` is False where an IHLS fit did not converge.

    Args:
        head: a GeometryHead (or pass ``ckpt``).
        ckpt: a GeometryHeadModule / EndToEndModule checkpoint whose head is loaded instead.
        device: where a ``ckpt`` head is loaded (a given ``head`` runs where it is).
        start: ``"head"`` (the head's own start, as trained), a start name (``poselib``,
            ``guided``, ``eight_point``, built with the defaults of
            ``conf/model/start/<name>.yaml``), or a start module.
        schedule: the steps after the start, each ``"ihls"`` or ``"pose"``.
        inlier_threshold: weight above which a match votes in the cheirality check.
        polish_iterations: Levenberg-Marquardt iterations of each pose step (>= 1).
        polish_kernel_px: Cauchy scale of the polish in pixels, > 0 (None: least squares).
        guard_px: truncation (pixels, > 0) of the MSAC score that decides between the
            start's pose and the learned one (module docstring); None: no guard.

    Raises:
        ValueError: a bad knob, neither or both of ``head`` and ``ckpt``, or an unreadable
            checkpoint (the message names it).
        FileNotFoundError: ``ckpt`` does not exist.
    """

    name = "learned"
    reported = ("start", "schedule", "polish_iterations", "guard_px")
    min_matches = 5

    def __init__(
        self, head: nn.Module | None = None, *, ckpt: str | Path | None = None,
        device: str | torch.device = "cpu", start: str | nn.Module = "poselib",
        schedule: Sequence[str] = DEFAULT_SCHEDULE, inlier_threshold: float = 0.5,
        polish_iterations: int = 10, polish_kernel_px: float | None = 1.0,
        guard_px: float | None = 2.0,
    ) -> None:
        if (ckpt is None) == (head is None):
            raise UsageError("learned: pass exactly one of head=module or ckpt=PATH")
        if ckpt is not None:
            head, _ = head_from_checkpoint(ckpt, device=device)
        if not isinstance(head, GeometryHead):
            raise UsageError(f"learned: needs a GeometryHead, got {type(head).__name__} "
                             "(DFE and ∇-RANSAC heads have estimators of their own)")
        super().__init__(head, inlier_threshold)
        self.checkpoint = None if ckpt is None else str(ckpt)
        steps = list(schedule)
        bad = [s for s in steps if s not in STEPS]
        if isinstance(schedule, str) or bad:
            raise UsageError(f"learned: schedule must be a list of {' / '.join(STEPS)}; "
                             f"got {schedule!r}")
        if int(polish_iterations) < 1:
            raise UsageError(f"learned: polish_iterations must be >= 1; got {polish_iterations}")
        if not (polish_kernel_px is None or polish_kernel_px > 0):
            raise UsageError(f"learned: polish_kernel_px must be > 0 or None; "
                             f"got {polish_kernel_px}")
        if not (guard_px is None or guard_px > 0):
            raise UsageError(f"learned: guard_px must be > 0 or None; got {guard_px}")
        self.guard_px = None if guard_px is None else float(guard_px)
        if isinstance(start, str):
            if start != "head" and start not in STARTS:
                raise UsageError(f"learned: start must be 'head' or one of "
                                 f"{', '.join(sorted(STARTS))}; got {start!r}")
            self.start = start
            self.start_module = head.start if start == "head" else build_start(start)
        elif isinstance(start, nn.Module):
            self.start, self.start_module = type(start).__name__, start
        else:
            raise UsageError(f"learned: start must be a name or a module; got {start!r}")
        self.schedule = steps
        self.polish_iterations = int(polish_iterations)
        self.polish_kernel_px = None if polish_kernel_px is None else float(polish_kernel_px)

    def __repr__(self) -> str:
        return (f"LearnedEstimator(start={self.start!r}, schedule={self.schedule}, "
                f"inlier_threshold={self.inlier_threshold}, "
                f"polish_iterations={self.polish_iterations}, "
                f"polish_kernel_px={self.polish_kernel_px}, guard_px={self.guard_px}, "
                f"ckpt={self.checkpoint!r})")

    def _poses(self, x0: Tensor, x1: Tensor, tau: Tensor, mask: Tensor, K0: Tensor,
               K1: Tensor, tau_schema: Any) -> tuple[Tensor, Tensor, Tensor, Tensor,
                                                     dict[str, Tensor]]:
        head: GeometryHead = self.head  # type: ignore[assignment]
        frame = head.prepare(x0, x1, tau, mask, K0, K1, tau_schema=tau_schema)
        gamma = head.start_weights(frame)
        fit = self.start_module(frame, gamma)
        Fc: Tensor | None = fit.Fc
        F = head.to_pixels(frame, fit.Fc)
        pose = None
        if fit.R is not None:
            pose = (fit.R, fit.t)
            if not bool(fit.has_pose.all()):  # the start fell back to an F on some pairs
                R, t = self._vote(F, gamma, frame)
                keep = fit.has_pose
                pose = (torch.where(keep[:, None, None], fit.R, R),
                        torch.where(keep[:, None], fit.t, t))
        converged = torch.ones(x0.shape[0], dtype=torch.bool, device=x0.device)
        finite = torch.isfinite(F).flatten(1).all(1)
        for step in self.schedule:
            gamma = head.reweight(frame, F, gamma)
            if step == "ihls":
                Fc, res = head.fit(frame, gamma, Fc)
                F, pose = head.to_pixels(frame, Fc), None
                converged = converged & res.converged & ~res.degenerate
                finite = finite & torch.isfinite(F).flatten(1).all(1)
                continue
            R, t = pose if pose is not None else self._vote(F, gamma, frame)
            R, t, _ = refine_pose(R, t, frame.x0, frame.x1, frame.K0, frame.K1, gamma,
                                  iterations=self.polish_iterations,
                                  kernel_px=self.polish_kernel_px)
            pose, Fc = (R, t), None
            F = fundamental_from_essential(skew(t) @ R, frame.K0, frame.K1)
        R, t = pose if pose is not None else self._vote(F, gamma, frame)
        info = {"converged": converged}
        if self.guard_px is not None and fit.R is not None:
            keep_start = fit.has_pose & (self._msac(fit.R, fit.t, frame)
                                         < self._msac(R, t, frame))
            R = torch.where(keep_start[:, None, None], fit.R.to(R.dtype), R)
            t = torch.where(keep_start[:, None], fit.t.to(t.dtype), t)
            info["kept_start"] = keep_start
        if fit.R is not None:
            start_only = fit.has_pose & (frame.mask.sum(-1) < self.fit_matches)
            R = torch.where(start_only[:, None, None], fit.R.to(R.dtype), R)
            t = torch.where(start_only[:, None], fit.t.to(t.dtype), t)
            finite = finite | start_only
            info["start_only"] = start_only
        return R, t, gamma, finite, info

    def _msac(self, R: Tensor, t: Tensor, frame: Any) -> Tensor:
        """(B,) MSAC cost of poses on all valid matches: sum of min(d^2, guard_px^2) with
        d the pixel Sampson distance; lower is better."""
        F = fundamental_from_essential(skew(t) @ R, frame.K0, frame.K1)
        d2 = sampson_distance(frame.x0, frame.x1, F, squared=True)
        d2 = torch.nan_to_num(d2, nan=float("inf")).clamp_max(self.guard_px ** 2)
        return (d2 * frame.valid).sum(-1)

    def _vote(self, F: Tensor, gamma: Tensor, frame: Any) -> tuple[Tensor, Tensor]:
        R, t, _ = pose_of_estimate(F, gamma, frame.x0, frame.x1, frame.mask, frame.K0,
                                   frame.K1, self.inlier_threshold)
        return R, t
