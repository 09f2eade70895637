"""The learned estimator: a trained :class:`twoview.models.GeometryHead` in the estimator slot.

A checkpoint's head is rebuilt by :func:`twoview.estimators.checkpoints.head_from_checkpoint`
from its config (``hyper_parameters.model``, a ``_target_`` into :mod:`twoview.models`).
"""

from __future__ import annotations

import time
from pathlib import Path
from typing import Any

import numpy as np
import torch
from torch import Tensor, nn

from twoview.estimators.base import Estimator, EstimatorResult, register
from twoview.estimators.checkpoints import head_from_checkpoint
from twoview.geometry import (
    essential_from_fundamental,
    fundamental_from_essential,
    skew,
    weighted_pose_from_essential,
)
from twoview.geometry.refine import cheirality_voters
from twoview.models import GeometryHead, PoseLibStart

__all__ = ["LearnedEstimator"]

MODES = ("fundamental", "essential")
POLISH_FROM = ("final", "start")
STARTS = ("head", "poselib")


class LearnedEstimator(Estimator):
    """Runs a GeometryHead (batched or per pair) and turns its final F_M into a pose.

    E = K1^T F_M K0 (``mode="fundamental"``) or the head's own final E (``mode="essential"``,
    which needs a head built with ``mode="essential"``), then
    :func:`twoview.geometry.weighted_pose_from_essential`, as in
    ``GeometryHeadModule.pose_errors``: the valid matches whose final weight gamma exceeds
    ``inlier_threshold`` vote in the cheirality check (all valid matches when fewer than 5
    do), then ``polish_iterations`` Levenberg-Marquardt steps refine (R, t) on the
    gamma-weighted, Cauchy-robust pixel Sampson error (the 8-point-type fit of the head
    minimises an algebraic error over the 8 degrees of freedom of F; the polish fits the 5
    of the pose). The head runs in eval mode under ``torch.no_grad`` (its train/eval flag is
    restored).

    ``inliers`` are the last weights (gamma_M, or the last re-weighting pass's) of the
    valid matches (N,) float. ``time_s`` of a batched call is the batch time divided by the
    batch size. ``info`` holds ``converged`` (every IHLS solve converged) and ``num_votes``.

    Args:
        head: a ``twoview.models.GeometryHead`` (or any module with its forward contract).
        device: device the head runs on.
        mode: "fundamental" or "essential" (see above).
        inlier_threshold: weight above which a match votes in the cheirality check.
        eval_iterations: if given, the number of refinement steps the head runs here (sets
            ``head.eval_iterations``; its g_ref is shared across steps, so any M >= 0 is the
            same model); None keeps the head's own setting.
        polish_iterations: pose-polish steps (0: the unpolished pose of the head's F_M).
        polish_kernel_px: Cauchy scale of the polish in pixels, > 0 (None: plain least
            squares).
        num_hypotheses: if given, the eval-mode hypothesis count of the head's guided start
            (sets ``head.init.eval_num_hypotheses``); None keeps the head's own setting.
        score_points: if given, the matches per pair that score the hypotheses (sets
            ``head.init.score_points``); None keeps the head's own setting.
        start: "head" (the head's own F_0 search) or "poselib", which replaces it at test
            time by :class:`twoview.models.PoseLibStart`: PoseLib's calibrated 5-point
            LO-RANSAC on the matches in the PROSAC order of gamma_0.
        start_threshold_px, start_max_iterations: that start's inlier threshold (pixels,
            Sampson) and iteration cap.
        start_min_weight: that start searches only the matches with gamma_0 above it (at
            least the 32 best; 0: all), see :class:`twoview.models.PoseLibStart`.
        polish_from: "final" polishes the pose of the head's F_M; "start" polishes the
            pose of its F_0 (with a calibrated start, its 5-point pose), still weighted by
            the final gamma_M, so the refinement steps only re-weight the matches.
        reweight_passes: after the polish, this many times: g_ref re-weights the matches
            from the residuals of the polished pose (one refinement step with that pose's F
            as the start, gamma_0 as its prior), and the polish runs again from that pose
            with the new weights (0: off).

    A batch is run in chunks of at most ``chunk_pairs`` pairs of similar match counts, each
    cut to its longest pair's valid matches (valid matches moved first, in order), so little
    time goes to padding. The head's eval mode is batch-invariant (see
    :class:`~twoview.models.GuidedHypothesisInit`), so a pair gets the same pose in any
    batch as alone, up to floating-point summation order.
    """

    name = "learned"
    reported = ("start", "polish_from", "polish_iterations", "polish_kernel_px",
                "reweight_passes")
    chunk_pairs = 4
    min_matches = 8

    def __init__(
        self, head: nn.Module, device: str | torch.device = "cpu", mode: str = "fundamental",
        inlier_threshold: float = 0.5, eval_iterations: int | None = None,
        polish_iterations: int = 10, polish_kernel_px: float | None = 1.0,
        num_hypotheses: int | None = None, score_points: int | None = None,
        start: str = "head", start_threshold_px: float = 2.0,
        start_max_iterations: int = 1000, polish_from: str = "final",
        start_min_weight: float = 0.0, reweight_passes: int = 0,
    ) -> None:
        if mode not in MODES:
            raise ValueError(f"mode must be one of {', '.join(MODES)}; got {mode!r}")
        if eval_iterations is not None:
            if int(eval_iterations) < 0:
                raise ValueError(f"eval_iterations must be >= 0 or None; got {eval_iterations}")
            if not hasattr(head, "eval_iterations"):
                raise ValueError("eval_iterations: the head has no eval_iterations setting")
            head.eval_iterations = int(eval_iterations)
        if int(polish_iterations) < 0 or not (polish_kernel_px is None or polish_kernel_px > 0):
            raise ValueError("learned: polish_iterations must be >= 0 and polish_kernel_px > 0 "
                             f"or None; got {polish_iterations} and {polish_kernel_px}")
        for knob, value in (("eval_num_hypotheses", num_hypotheses),
                            ("score_points", score_points)):
            if value is None:
                continue
            init = getattr(head, "init", None)
            if init is None or not hasattr(init, knob):
                raise ValueError(f"learned: {knob} needs a head with a guided start "
                                 "(model/init=guided)")
            if int(value) < (8 if knob == "score_points" else 1):
                raise ValueError(f"learned: {knob} must be >= "
                                 f"{8 if knob == 'score_points' else 1}; got {value}")
            setattr(init, knob, int(value))
        if start not in STARTS:
            raise ValueError(f"learned: start must be one of {', '.join(STARTS)}; got {start!r}")
        if polish_from not in POLISH_FROM:
            raise ValueError(f"learned: polish_from must be one of {', '.join(POLISH_FROM)}; "
                             f"got {polish_from!r}")
        if int(reweight_passes) < 0:
            raise ValueError(f"learned: reweight_passes must be >= 0; got {reweight_passes}")
        if int(reweight_passes) and not isinstance(head, GeometryHead):
            raise ValueError("learned: reweight_passes needs a GeometryHead (its g_ref)")
        self.reweight_passes = int(reweight_passes)
        self.polish_iterations = int(polish_iterations)
        self.polish_kernel_px = None if polish_kernel_px is None else float(polish_kernel_px)
        self.start = start
        self.start_module = (PoseLibStart(threshold_px=start_threshold_px,
                                          max_iterations=start_max_iterations,
                                          min_iterations=min(100, int(start_max_iterations)),
                                          min_weight=start_min_weight)
                             if start == "poselib" else None)
        self.polish_from = polish_from
        self.device = torch.device(device)
        self.head = head.to(self.device)
        self.mode = mode
        self.inlier_threshold = float(inlier_threshold)

    @classmethod
    def from_checkpoint(
        cls, path: str | Path, device: str | torch.device = "cpu",
        inlier_threshold: float | None = None, polish_iterations: int | None = None,
        polish_kernel_px: float | None = None, **knobs: Any,
    ) -> LearnedEstimator:
        """Load the head of a GeometryHeadModule or EndToEndModule Lightning checkpoint.

        Args:
            path: checkpoint file.
            device: map_location and the device the head runs on.
            inlier_threshold: None uses the module's ``inlier_threshold`` hyperparameter
                (0.5 when absent).
            polish_iterations, polish_kernel_px: None uses the module's hyperparameters
                (10 and 1.0 when absent), so eval polishes as validation did.
            **knobs: the other constructor arguments (``mode``, ``eval_iterations``,
                ``start``, ...; see the class docstring). ``eval_iterations``,
                ``num_hypotheses`` and ``score_points`` left None keep the checkpoint's.

        Raises:
            FileNotFoundError: if ``path`` does not exist (the message names it).
            ValueError: naming the file, when it is corrupt, truncated or holds no head
                (:func:`~twoview.estimators.checkpoints.head_from_checkpoint`).
        """
        path = Path(path)
        if not path.is_file():
            raise FileNotFoundError(f"learned estimator: checkpoint not found: {path}")
        head, hparams = head_from_checkpoint(path, device=device)
        if inlier_threshold is None:
            inlier_threshold = float(hparams.get("inlier_threshold", 0.5))
        if polish_iterations is None:
            polish_iterations = int(hparams.get("polish_iterations", 10))
        if polish_kernel_px is None:
            polish_kernel_px = hparams.get("polish_kernel_px", 1.0)
        est = cls(head, device=device, inlier_threshold=inlier_threshold,
                  polish_iterations=polish_iterations, polish_kernel_px=polish_kernel_px,
                  **knobs)
        est.checkpoint = str(path)
        return est

    def settings(self) -> dict[str, Any]:
        """The reported knobs, plus the start's threshold and iteration cap (``start="poselib"``)
        or the head's eval-mode hypothesis count (a guided start)."""
        out = super().settings()
        if hasattr(self.head, "eval_iterations"):  # DFE and grad-RANSAC heads have none
            out["eval_iterations"] = self.head.eval_iterations
        init = getattr(self.head, "init", None)
        if self.start_module is not None:
            out["start_threshold_px"] = self.start_module.threshold_px
            out["start_max_iterations"] = self.start_module.max_iterations
            out["start_min_weight"] = self.start_module.min_weight
        elif init is not None and hasattr(init, "eval_num_hypotheses"):
            out["num_hypotheses"] = init.eval_num_hypotheses
        return out

    def __repr__(self) -> str:
        ckpt = getattr(self, "checkpoint", None)
        return (f"LearnedEstimator(head={type(self.head).__name__}, device={str(self.device)!r}, "
                f"mode={self.mode!r}, inlier_threshold={self.inlier_threshold}, "
                f"polish_iterations={self.polish_iterations}, start={self.start!r}, "
                f"polish_from={self.polish_from!r}, ckpt={ckpt!r})")

    # ------------------------------------------------------------------ running
    def _run(
        self, x0: Tensor, x1: Tensor, tau: Tensor, mask: Tensor, K0: Tensor, K1: Tensor,
        tau_schema: Any = None,
    ) -> list[EstimatorResult]:
        """Batched forward + pose. Inputs (B, N, .) on any device; see estimate_batch.

        Pairs are sorted by their valid-match count and run ``chunk_pairs`` at a time, each
        chunk cut to its longest pair (valid matches first, in their order)."""
        mask = mask.bool()
        counts = mask.sum(1)
        order = torch.argsort(counts, stable=True).tolist()
        results: list[EstimatorResult | None] = [None] * len(order)
        for start in range(0, len(order), self.chunk_pairs):
            rows = torch.tensor(order[start:start + self.chunk_pairs])
            n = max(int(counts[rows].max()), self.min_matches)
            cols = torch.argsort((~mask[rows]).to(torch.int8), dim=1, stable=True)[:, :n]
            schema = tau_schema
            if isinstance(tau_schema, list) and not all(isinstance(c, str) for c in tau_schema):
                schema = [tau_schema[i] for i in rows.tolist()]

            def take(t: Tensor, r: Tensor = rows, c: Tensor = cols) -> Tensor:
                return torch.take_along_dim(t[r], c.view(*c.shape, *([1] * (t.ndim - 2))), 1)

            chunk = self._run_chunk(take(x0), take(x1), take(tau), take(mask), K0[rows],
                                    K1[rows], schema)
            for i, res in zip(rows.tolist(), chunk, strict=True):
                results[i] = res
        return results  # type: ignore[return-value]

    def _run_chunk(
        self, x0: Tensor, x1: Tensor, tau: Tensor, mask: Tensor, K0: Tensor, K1: Tensor,
        tau_schema: Any = None,
    ) -> list[EstimatorResult]:
        """One head forward + pose on (B, N, .) inputs."""
        dev, f64 = self.device, torch.float64
        x0, x1 = x0.to(dev, f64), x1.to(dev, f64)
        K0, K1 = K0.to(dev, f64), K1.to(dev, f64)
        tau, mask = tau.to(dev, torch.float32), mask.to(dev).bool()
        # heads without a start of their own (DFE, ∇-RANSAC) take no start
        extra: dict[str, Any] = {}
        if self.start_module is not None:
            extra["start"] = self.start_module
        if self.polish_from == "start" and isinstance(self.head, GeometryHead):
            extra["solve_last"] = False  # F_M is never read: only gamma_M is
        out = self._forward(x0, x1, tau, mask, K0, K1, tau_schema=tau_schema, **extra)
        pick = 0 if self.polish_from == "start" else -1
        F = out["F"][pick].to(f64)
        w = out["weights"][-1].to(f64)
        if self.mode == "essential":
            if out.get("E") is None:
                raise ValueError("learned: mode='essential' needs a head built in essential mode")
            E = out["E"][pick].to(f64)
        else:
            E = essential_from_fundamental(F, K0, K1)
        finite = torch.isfinite(F).flatten(1).all(1) & torch.isfinite(E).flatten(1).all(1)
        E = torch.where(finite[:, None, None], E, torch.eye(3, dtype=f64, device=dev))
        R, t = weighted_pose_from_essential(
            E, x0, x1, K0, K1, w, mask, vote_threshold=self.inlier_threshold,
            polish_iterations=self.polish_iterations, polish_kernel_px=self.polish_kernel_px)
        for _ in range(self.reweight_passes):
            R, t, w = self._reweight(x0, x1, tau, mask, K0, K1, tau_schema, R, t,
                                     out["weights"][0])
        vote = cheirality_voters(w, mask, self.inlier_threshold)
        converged = out.get("converged")
        results = []
        for i in range(x0.shape[0]):
            m = mask[i]
            n = int(m.sum())
            info: dict[str, Any] = {"num_votes": int(vote[i].sum())}
            if converged is not None:
                info["converged"] = bool(converged[i])
            if n < self.min_matches or not bool(finite[i]):
                reason = "too_few_matches" if n < self.min_matches else "non_finite_output"
                results.append(self._fail(reason, f"{reason} (n={n})", **info))
                continue
            results.append(EstimatorResult(
                R=R[i].cpu().numpy(), t=t[i].cpu().numpy(), F=F[i].cpu().numpy(),
                E=(E[i] / E[i].norm()).cpu().numpy(), inliers=w[i][m].cpu().numpy(),
                success=True, info=info,
            ))
        return results

    def _forward(self, *args: Any, **kwargs: Any) -> dict[str, Any]:
        """The head's forward in eval mode without autograd (its train flag is restored)."""
        was_training = self.head.training
        self.head.eval()
        try:
            with torch.no_grad():
                return self.head(*args, **kwargs)
        finally:
            self.head.train(was_training)

    def _reweight(
        self, x0: Tensor, x1: Tensor, tau: Tensor, mask: Tensor, K0: Tensor, K1: Tensor,
        tau_schema: Any, R: Tensor, t: Tensor, gamma0: Tensor,
    ) -> tuple[Tensor, Tensor, Tensor]:
        """One re-weighting pass from the pose (R (B, 3, 3), t (B, 3)): its weights (B, N)
        from g_ref (with the first forward's gamma_0 (B, N)), then the polish from that pose
        with them."""
        E = skew(t) @ R
        F = fundamental_from_essential(E, K0, K1)
        out = self._forward(x0, x1, tau, mask, K0, K1, tau_schema=tau_schema, start=F,
                            steps=1, solve_last=False, gamma0=gamma0)
        w = out["weights"][-1].to(x0.dtype)
        R, t = weighted_pose_from_essential(
            E, x0, x1, K0, K1, w, mask, vote_threshold=self.inlier_threshold,
            polish_iterations=self.polish_iterations, polish_kernel_px=self.polish_kernel_px)
        return R, t, w

    def _estimate(
        self, x0: np.ndarray, x1: np.ndarray, K0: np.ndarray, K1: np.ndarray,
        tau: np.ndarray | None,
    ) -> EstimatorResult:
        if tau is None:
            raise ValueError("learned: the GeometryHead needs tau (N, 4) side features")
        n = x0.shape[0]
        return self._run(
            torch.from_numpy(x0)[None], torch.from_numpy(x1)[None], torch.from_numpy(tau)[None],
            torch.ones(1, n, dtype=torch.bool), torch.from_numpy(K0)[None],
            torch.from_numpy(K1)[None],
        )[0]

    def estimate_batch(self, batch: dict[str, Any]) -> list[EstimatorResult]:
        """Run the head once on a whole collated batch.

        Args:
            batch: ``collate_pairs`` output with ``x0``, ``x1`` (B, M, 2), ``tau`` (B, M, 4),
                ``mask`` (B, M), ``K0``, ``K1`` (B, 3, 3), and ``tau_schema`` (one per pair)
                where the items name their tau channels.

        Returns:
            B results; pairs with fewer than 8 valid matches or a non-finite F fail. A
            ``LinAlgError`` in the batched solve falls back to per-pair calls.

        Raises:
            ValueError: the batch's ``tau_schema`` is not the head's (see
                :mod:`twoview.models.tau_schema`).
        """
        start = time.perf_counter()
        x0 = torch.as_tensor(batch["x0"])
        mask = torch.as_tensor(batch.get("mask", torch.ones(x0.shape[:2], dtype=torch.bool)))
        if x0.shape[1] < self.min_matches:
            results = [self._fail("too_few_matches", f"{x0.shape[1]} matches")
                       for _ in range(x0.shape[0])]
        else:
            try:
                results = self._run(
                    x0, torch.as_tensor(batch["x1"]), torch.as_tensor(batch["tau"]), mask,
                    torch.as_tensor(batch["K0"]), torch.as_tensor(batch["K1"]),
                    batch.get("tau_schema"),
                )
            except (torch.linalg.LinAlgError, np.linalg.LinAlgError):
                return super().estimate_batch(batch)
        per_pair = (time.perf_counter() - start) / max(len(results), 1)
        for r in results:
            r.time_s = per_pair
        return results


@register("learned")
def build_learned(
    ckpt: str | Path | None = None, head: nn.Module | None = None,
    device: str | torch.device = "cpu", mode: str = "fundamental",
    inlier_threshold: float | None = None, eval_iterations: int | None = None,
    polish_iterations: int | None = None, polish_kernel_px: float | None = None,
    num_hypotheses: int | None = None, score_points: int | None = None,
    start: str = "head", start_threshold_px: float = 2.0, start_max_iterations: int = 1000,
    polish_from: str = "final", start_min_weight: float = 0.0, reweight_passes: int = 0,
) -> LearnedEstimator:
    """Registry factory: ``build("learned", ckpt=PATH)`` or ``build("learned", head=module)``.

    Raises:
        ValueError: if neither or both of ``ckpt`` and ``head`` are given, or ``ckpt`` is
            not a readable head checkpoint.
        FileNotFoundError: if ``ckpt`` does not exist.
    """
    if (ckpt is None) == (head is None):
        raise ValueError("build('learned', ...): pass exactly one of ckpt=PATH or head=module")
    knobs = dict(device=device, mode=mode, eval_iterations=eval_iterations,
                 num_hypotheses=num_hypotheses, score_points=score_points, start=start,
                 start_threshold_px=start_threshold_px, start_max_iterations=start_max_iterations,
                 polish_from=polish_from, start_min_weight=start_min_weight,
                 reweight_passes=reweight_passes)
    if ckpt is not None:
        return LearnedEstimator.from_checkpoint(
            ckpt, inlier_threshold=inlier_threshold, polish_iterations=polish_iterations,
            polish_kernel_px=polish_kernel_px, **knobs)
    return LearnedEstimator(
        head, inlier_threshold=0.5 if inlier_threshold is None else inlier_threshold,
        polish_iterations=10 if polish_iterations is None else polish_iterations,
        polish_kernel_px=1.0 if polish_kernel_px is None else polish_kernel_px, **knobs)
