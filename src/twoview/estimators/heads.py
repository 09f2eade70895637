"""Trained heads in the estimator slot: batching, the eval-mode call, the result contract.

:class:`HeadEstimator` is the base of the estimators that run a trained head on batches of
matches (``learned``, ``dfe``). A subclass turns one chunk of pairs into poses; the base
sorts the pairs of a batch by match count, cuts padding, and builds the results, whose
``F``, ``E``, ``R``, ``t`` and ``inliers`` all describe the returned pose:
``E = [t]_x R``, ``F = K1^-T E K0^-1`` (both unit Frobenius) and ``inliers`` the weights the
pose was fitted (or voted) with.

:func:`pose_of_estimate` is the one way from a head's F and weights to a pose, shared by
:class:`ForwardHeadEstimator` and the Lightning validation of the training-time pipeline.
"""

from __future__ import annotations

import time
from collections.abc import Iterator
from contextlib import contextmanager
from typing import Any

import numpy as np
import torch
from torch import Tensor, nn

from twoview.errors import UsageError
from twoview.estimators.base import Estimator, EstimatorResult
from twoview.geometry import (
    essential_from_fundamental,
    fundamental_from_essential,
    skew,
    weighted_pose_from_essential,
)

__all__ = ["ForwardHeadEstimator", "HeadEstimator", "pose_of_estimate"]


def pose_of_estimate(
    F: Tensor, weights: Tensor, x0: Tensor, x1: Tensor, mask: Tensor, K0: Tensor, K1: Tensor,
    vote_threshold: float, polish_iterations: int = 0, polish_kernel_px: float | None = 1.0,
) -> tuple[Tensor, Tensor, Tensor]:
    """The pose of a pixel F (B, 3, 3) with per-match weights (B, N).

    E = K1^T F K0; the valid matches whose weight exceeds ``vote_threshold`` vote in the
    cheirality check (all valid ones where fewer than 5 do), then ``polish_iterations``
    steps of :func:`twoview.geometry.refine_pose` (0: none). A non-finite F gives the
    identity E and is flagged.

    Returns:
        R (B, 3, 3), t (B, 3) unit, float64, and ``finite`` (B,) bool.
    """
    f64 = torch.float64
    F = F.to(f64)
    finite = torch.isfinite(F).flatten(1).all(1)
    F = torch.where(finite[:, None, None], F, torch.eye(3, dtype=f64, device=F.device))
    K0, K1 = K0.to(f64), K1.to(f64)
    R, t = weighted_pose_from_essential(
        essential_from_fundamental(F, K0, K1), x0.to(f64), x1.to(f64), K0, K1,
        weights.to(f64), mask, vote_threshold=vote_threshold,
        polish_iterations=polish_iterations, polish_kernel_px=polish_kernel_px)
    return R, t, finite


def _unit(M: Tensor) -> Tensor:
    return M / M.flatten(1).norm(dim=1).clamp_min(1e-300)[:, None, None]


class HeadEstimator(Estimator):
    """Runs a trained head (B, N) batch-wise; subclasses implement :meth:`_poses`.

    The head runs on its own device, in eval mode without autograd (its train flag is
    restored); the estimator never moves or changes it. A batch is run in chunks of at most
    :attr:`chunk_pairs` pairs of similar match counts, each cut to its longest pair's valid
    matches (valid matches first, in order), so little time goes to padding. The heads'
    eval mode is batch-invariant, so a pair gets the same pose in any batch as alone, up to
    floating-point summation order. ``time_s`` of a batched call is the batch time divided
    by the batch size.

    Args:
        head: the trained head.
        inlier_threshold: weight above which a match votes in a cheirality check.
    """

    chunk_pairs = 4
    min_matches = 8
    fit_matches = 8
    """The fewest valid matches the head's own fits take; chunks are at least this wide.
    A subclass with a lower ``min_matches`` serves its shorter pairs another way."""

    def __init__(self, head: nn.Module, inlier_threshold: float = 0.5) -> None:
        if not 0 <= float(inlier_threshold) < 1:
            raise UsageError(f"{self.name}: inlier_threshold must lie in [0, 1); "
                             f"got {inlier_threshold}")
        self.head = head
        self.inlier_threshold = float(inlier_threshold)
        self.checkpoint: str | None = None

    @property
    def device(self) -> torch.device:
        param = next(self.head.parameters(), None)
        return torch.device("cpu") if param is None else param.device

    @contextmanager
    def _inference(self) -> Iterator[None]:
        was_training = self.head.training
        self.head.eval()
        try:
            with torch.no_grad():
                yield
        finally:
            self.head.train(was_training)

    def _poses(self, x0: Tensor, x1: Tensor, tau: Tensor, mask: Tensor, K0: Tensor,
               K1: Tensor, tau_schema: Any) -> tuple[Tensor, Tensor, Tensor, Tensor,
                                                     dict[str, Tensor]]:
        """R (B, 3, 3), t (B, 3), the final weights (B, N), ``finite`` (B,) and per-pair
        (B,) diagnostics, from float64 (B, N, .) inputs on the head's device."""
        raise NotImplementedError

    def _run(self, x0: Tensor, x1: Tensor, tau: Tensor, mask: Tensor, K0: Tensor, K1: Tensor,
             tau_schema: Any = None) -> list[EstimatorResult]:
        mask = mask.bool()
        counts = mask.sum(1)
        order = torch.argsort(counts, stable=True).tolist()
        results: list[EstimatorResult | None] = [None] * len(order)
        for first in range(0, len(order), self.chunk_pairs):
            rows = torch.tensor(order[first:first + self.chunk_pairs])
            n = int(counts[rows].max())
            cols = torch.argsort((~mask[rows]).to(torch.int8), dim=1, stable=True)[:, :n]
            schema = tau_schema
            if isinstance(tau_schema, list) and not all(isinstance(c, str) for c in tau_schema):
                schema = [tau_schema[i] for i in rows.tolist()]

            def take(t: Tensor, r: Tensor = rows, c: Tensor = cols) -> Tensor:
                return torch.take_along_dim(t[r], c.view(*c.shape, *([1] * (t.ndim - 2))), 1)

            parts = [take(a) for a in (x0, x1, tau, mask)]
            if n < self.fit_matches:  # padded to the fits' width; padding is masked out
                pad = self.fit_matches - n
                parts = [torch.cat([a, a.new_zeros(a.shape[0], pad, *a.shape[2:])], 1)
                         for a in parts]
            chunk = self._run_chunk(*parts, K0[rows], K1[rows], schema)
            for i, res in zip(rows.tolist(), chunk, strict=True):
                results[i] = res
        return results  # type: ignore[return-value]

    def _run_chunk(self, x0: Tensor, x1: Tensor, tau: Tensor, mask: Tensor, K0: Tensor,
                   K1: Tensor, tau_schema: Any) -> list[EstimatorResult]:
        dev, f64 = self.device, torch.float64
        x0, x1, K0, K1 = (a.to(dev, f64) for a in (x0, x1, K0, K1))
        tau, mask = tau.to(dev, torch.float32), mask.to(dev).bool()
        with self._inference():
            R, t, w, finite, diag = self._poses(x0, x1, tau, mask, K0, K1, tau_schema)
        finite = finite & torch.isfinite(R).flatten(1).all(1) & torch.isfinite(t).all(1)
        E = skew(t) @ R
        F = _unit(fundamental_from_essential(E, K0, K1))
        E = _unit(E)
        results = []
        for i in range(x0.shape[0]):
            n = int(mask[i].sum())
            info = {k: v[i].item() for k, v in diag.items()}
            if n < self.min_matches:
                results.append(self._too_few(n, **info))
                continue
            if n < self.fit_matches and not info.get("start_only", False):
                results.append(self._fail("too_few_matches", f"{n} < {self.fit_matches} "
                                          "matches and no pose from the start", n=n, **info))
                continue
            if not bool(finite[i]):
                results.append(self._fail("non_finite_output",
                                          f"a non-finite pose from {n} matches", **info))
                continue
            results.append(EstimatorResult(
                R=R[i].cpu().numpy(), t=t[i].cpu().numpy(), F=F[i].cpu().numpy(),
                E=E[i].cpu().numpy(), inliers=w[i][mask[i]].to(f64).cpu().numpy(),
                success=True, info=info))
        return results

    def _estimate(self, x0: np.ndarray, x1: np.ndarray, K0: np.ndarray, K1: np.ndarray,
                  tau: np.ndarray | None) -> EstimatorResult:
        if tau is None:
            raise UsageError(f"{self.name}: the head needs tau (N, 4) side features")
        return self._run(
            torch.from_numpy(x0)[None], torch.from_numpy(x1)[None], torch.from_numpy(tau)[None],
            torch.ones(1, x0.shape[0], dtype=torch.bool), torch.from_numpy(K0)[None],
            torch.from_numpy(K1)[None])[0]

    def estimate_batch(self, batch: dict[str, Any]) -> list[EstimatorResult]:
        """Run the head on a whole collated batch.

        Args:
            batch: ``collate_pairs`` output with ``x0``, ``x1`` (B, M, 2), ``tau`` (B, M, 4),
                ``mask`` (B, M), ``K0``, ``K1`` (B, 3, 3), and ``tau_schema`` (one per pair)
                where the items name their tau channels.

        Returns:
            B results; pairs with fewer than ``min_matches`` valid matches or a non-finite
            pose fail (so do pairs under ``fit_matches`` that the subclass cannot serve). A
            ``LinAlgError`` in the batched run falls back to per-pair calls.

        Raises:
            ValueError: the batch's ``tau_schema`` is not the head's.
        """
        start = time.perf_counter()
        x0 = torch.as_tensor(batch["x0"])
        mask = torch.as_tensor(batch.get("mask", torch.ones(x0.shape[:2], dtype=torch.bool)))
        if x0.shape[1] < self.min_matches:
            results = [self._too_few(x0.shape[1]) for _ in range(x0.shape[0])]
        else:
            try:
                results = self._run(
                    x0, torch.as_tensor(batch["x1"]), torch.as_tensor(batch["tau"]), mask,
                    torch.as_tensor(batch["K0"]), torch.as_tensor(batch["K1"]),
                    batch.get("tau_schema"))
            except (torch.linalg.LinAlgError, np.linalg.LinAlgError):
                return super().estimate_batch(batch)
        per_pair = (time.perf_counter() - start) / max(len(results), 1)
        for r in results:
            r.time_s = per_pair
        return results


class ForwardHeadEstimator(HeadEstimator):
    """A head with the GeometryHead forward contract, run as trained: the pose of its final
    F_M (:func:`pose_of_estimate` with the final weights), optionally polished.

    Args:
        head: the head (``forward(x0, x1, tau, mask, K0, K1, tau_schema=...)`` returning
            ``"F"`` and ``"weights"`` lists).
        inlier_threshold: weight above which a match votes in the cheirality check.
        polish_iterations: pose-polish steps after the vote (0: none).
        polish_kernel_px: Cauchy scale of the polish in pixels (None: least squares).
    """

    name = "head"
    reported = ("polish_iterations",)

    def __init__(self, head: nn.Module, inlier_threshold: float = 0.5,
                 polish_iterations: int = 0, polish_kernel_px: float | None = 1.0) -> None:
        super().__init__(head, inlier_threshold)
        if int(polish_iterations) < 0:
            raise UsageError(f"{self.name}: polish_iterations must be >= 0; "
                             f"got {polish_iterations}")
        self.polish_iterations = int(polish_iterations)
        self.polish_kernel_px = polish_kernel_px

    def _poses(self, x0: Tensor, x1: Tensor, tau: Tensor, mask: Tensor, K0: Tensor,
               K1: Tensor, tau_schema: Any) -> tuple[Tensor, Tensor, Tensor, Tensor,
                                                     dict[str, Tensor]]:
        out = self.head(x0, x1, tau, mask, K0, K1, tau_schema=tau_schema)
        w = out["weights"][-1].to(torch.float64)
        R, t, finite = pose_of_estimate(out["F"][-1], w, x0, x1, mask, K0, K1,
                                        self.inlier_threshold, self.polish_iterations,
                                        self.polish_kernel_px)
        return R, t, w, finite, {"converged": out["converged"]}
