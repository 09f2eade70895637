"""Relative-pose AUC, the LoFTR / SuperGlue evaluation protocol.

A pair's pose error is ``max(R_err, t_err)`` in degrees. The AUC at a threshold ``thr`` is
the area under the recall-vs-error curve on ``[0, thr]``, divided by ``thr``; the curve is
built with a ``0`` prepended to the sorted errors and is held flat after the last error
below ``thr``.

Failures (no pose, too few matches) are encoded as ``inf``. ``NaN`` is treated as ``inf``:
a NaN error almost always comes from a failed solve, so it counts as a failure rather
than being dropped, which would inflate the AUC.
"""

from __future__ import annotations

import hashlib
from collections.abc import Sequence
from typing import Any

import numpy as np
import torch
from torch import Tensor
from torchmetrics import Metric
from torchmetrics.utilities import dim_zero_cat

Thresholds = Sequence[float]


def _to_numpy(x: Any) -> np.ndarray:
    if isinstance(x, Tensor):
        return x.detach().cpu().to(torch.float64).numpy()
    return np.asarray(x, dtype=np.float64)


def pose_error(err_R: Any, err_t: Any) -> Any:
    """Pose error of each pair: the element-wise maximum of rotation and translation errors.

    NaN propagates (and :func:`pose_auc` then counts the pair as a failure).

    Args:
        err_R: (N,) rotation errors in degrees; tensor, array or list.
        err_t: (N,) translation errors in degrees, same shape as ``err_R``.

    Returns:
        (N,) pose errors: a tensor if either input is a tensor (on ``err_R``'s device when it
        is one), otherwise a float64 numpy array.
    """
    if isinstance(err_R, Tensor) or isinstance(err_t, Tensor):
        ref = err_R if isinstance(err_R, Tensor) else err_t
        a = torch.as_tensor(err_R, device=ref.device)
        b = torch.as_tensor(err_t, device=ref.device)
        if a.shape != b.shape:
            raise ValueError(
                f"err_R and err_t differ in shape: {tuple(a.shape)} vs {tuple(b.shape)}"
            )
        dtype = torch.promote_types(a.dtype, b.dtype)
        return torch.maximum(a.to(dtype), b.to(dtype))
    a, b = _to_numpy(err_R), _to_numpy(err_t)
    if a.shape != b.shape:
        raise ValueError(f"err_R and err_t differ in shape: {a.shape} vs {b.shape}")
    return np.maximum(a, b)


def pose_auc(errors: Any, thresholds: Thresholds = (5, 10, 20)) -> dict[float, float]:
    """AUC of the pose-error recall curve at each threshold (LoFTR / SuperGlue formula).

    Args:
        errors: (N,) pose errors in degrees, N >= 1; tensor, array or list. ``inf`` and
            ``NaN`` count as failures.
        thresholds: positive, finite thresholds in degrees.

    Returns:
        ``{thr: auc}`` for each threshold as given (same key objects), each AUC a fraction
        in [0, 1].

    Raises:
        ValueError: if ``errors`` is empty, not 1-D or negative, or a threshold is not a
            positive finite number.
    """
    err = _to_numpy(errors)
    if err.ndim != 1:
        raise ValueError(f"errors must be 1-D, got shape {err.shape}")
    if err.size == 0:
        raise ValueError("pose_auc needs at least one error, got none")
    err = np.where(np.isnan(err), np.inf, err)
    if (err < 0).any():
        raise ValueError("pose errors must be non-negative")
    if len(thresholds) == 0:
        raise ValueError("thresholds must not be empty")

    err = np.concatenate([[0.0], np.sort(err)])
    recall = np.linspace(0.0, 1.0, len(err))
    aucs: dict[float, float] = {}
    for thr in thresholds:
        t = float(thr)
        if not (np.isfinite(t) and t > 0):
            raise ValueError(f"thresholds must be positive and finite, got {thr!r}")
        i = int(np.searchsorted(err, t))
        x = np.concatenate([err[:i], [t]])
        y = np.concatenate([recall[:i], [recall[i - 1]]])
        aucs[thr] = float(np.trapezoid(y, x) / t)
    return aucs


def hash_pair_ids(pair_ids: Sequence[str]) -> Tensor:
    """Stable 64-bit ids for pair names, equal in every process and every run.

    Python's ``hash`` is salted per process, so it cannot be used to match pairs across
    DDP ranks. This takes the first 8 bytes of BLAKE2b of the UTF-8 name.

    Args:
        pair_ids: B pair names.

    Returns:
        (B,) int64 tensor.
    """
    if isinstance(pair_ids, str):
        raise TypeError("pair_ids must be a sequence of str, not a single str")
    out = []
    for pid in pair_ids:
        if not isinstance(pid, str):
            raise TypeError(f"pair ids must be str, got {type(pid).__name__}")
        digest = hashlib.blake2b(pid.encode("utf-8"), digest_size=8).digest()
        out.append(int.from_bytes(digest, "little", signed=True))
    return torch.tensor(out, dtype=torch.int64)


def _key(thr: float) -> str:
    return f"auc@{thr:g}"


class PoseAUC(Metric):
    """Pose AUC over an epoch, synced across DDP ranks and deduplicated by pair id.

    A ``DistributedSampler`` pads the last batches with repeated samples, so the gathered
    states can hold the same pair twice; :meth:`compute` keeps the first occurrence of each
    pair id (in rank order after a sync) before computing the AUC.

    ``compute`` with no pairs raises ``RuntimeError`` rather than returning a made-up AUC.
    Every rank should call ``update`` at least once before a synced ``compute`` (a
    ``DistributedSampler`` guarantees this).

    Args:
        thresholds: AUC thresholds in degrees.
        **kwargs: passed to :class:`torchmetrics.Metric`.

    Example:
        >>> m = PoseAUC()
        >>> m.update(torch.tensor([1.0, 30.0]), torch.tensor([2.0, 1.0]), ["a", "b"])
        >>> out = m.compute()  # {"auc@5", "auc@10", "auc@20", "n_pairs"}
    """

    is_differentiable = False
    higher_is_better = True
    full_state_update = False

    err_R: list[Tensor]
    err_t: list[Tensor]
    pair_hash: list[Tensor]

    def __init__(self, thresholds: Thresholds = (5, 10, 20), **kwargs: Any) -> None:
        super().__init__(**kwargs)
        if len(thresholds) == 0 or any(not (float(t) > 0 and np.isfinite(t)) for t in thresholds):
            raise ValueError(f"thresholds must be positive and finite, got {thresholds!r}")
        self.thresholds = tuple(thresholds)
        # List states with "cat": ranks may hold different numbers of pairs.
        self.add_state("err_R", default=[], dist_reduce_fx="cat")
        self.add_state("err_t", default=[], dist_reduce_fx="cat")
        self.add_state("pair_hash", default=[], dist_reduce_fx="cat")

    def update(self, err_R: Tensor, err_t: Tensor, pair_ids: Sequence[str]) -> None:
        """Add a batch of per-pair errors.

        Args:
            err_R: (B,) rotation errors in degrees (``inf`` for failures).
            err_t: (B,) translation errors in degrees.
            pair_ids: B unique pair names, e.g. ``"scene0707_00/15_585"``.
        """
        err_R = torch.as_tensor(err_R, device=self.device).detach()
        err_t = torch.as_tensor(err_t, device=self.device).detach()
        ids = hash_pair_ids(pair_ids).to(self.device)
        if err_R.ndim != 1 or err_R.shape != err_t.shape or err_R.shape[0] != ids.shape[0]:
            raise ValueError(
                "expected err_R (B,), err_t (B,) and B pair ids, got "
                f"{tuple(err_R.shape)}, {tuple(err_t.shape)} and {ids.shape[0]}"
            )
        self.err_R.append(err_R.to(torch.float64))
        self.err_t.append(err_t.to(torch.float64))
        self.pair_hash.append(ids)

    def _unique_errors(self) -> Tensor:
        if isinstance(self.pair_hash, list) and len(self.pair_hash) == 0:
            raise RuntimeError("PoseAUC.compute() called with no pairs; call update() first")
        ids = dim_zero_cat(self.pair_hash).cpu().numpy()
        if ids.size == 0:
            raise RuntimeError("PoseAUC.compute() called with no pairs; call update() first")
        err = pose_error(dim_zero_cat(self.err_R).cpu(), dim_zero_cat(self.err_t).cpu())
        _, first = np.unique(ids, return_index=True)
        return err[torch.from_numpy(np.sort(first))]

    def compute(self) -> dict[str, Tensor]:
        """AUCs over the unique pairs seen so far.

        Returns:
            ``{"auc@5": (), "auc@10": (), "auc@20": (), "n_pairs": ()}`` (keys follow
            ``thresholds``): float64 AUC fractions and the int64 number of unique pairs.

        Raises:
            RuntimeError: if no pair was added.
        """
        err = self._unique_errors()
        aucs = pose_auc(err, self.thresholds)
        out = {
            _key(t): torch.tensor(aucs[t], dtype=torch.float64, device=self.device)
            for t in self.thresholds
        }
        out["n_pairs"] = torch.tensor(err.shape[0], dtype=torch.int64, device=self.device)
        return out

    @property
    def n_pairs(self) -> int:
        """Number of unique pairs in the (local, unsynced) state; 0 before any update."""
        if isinstance(self.pair_hash, list) and len(self.pair_hash) == 0:
            return 0
        return int(np.unique(dim_zero_cat(self.pair_hash).cpu().numpy()).size)
