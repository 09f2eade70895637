"""The estimator slot: one result type, one call signature, a registry.

Every relative-pose estimator (OpenCV baselines, classic IHLS, the learned head) is an
:class:`Estimator`: ``estimator(x0, x1, K0, K1, tau=None) -> EstimatorResult``. Numerical
failures (``cv2.error``, ``LinAlgError``, too few matches, non-finite input or output)
become ``success=False`` results rather than exceptions, so a benchmark counts them as
infinite errors and goes on; a warning is logged once per estimator and failure kind.

Example:
    >>> est = build("magsac_px", threshold_px=1.0)
    >>> res = est(x0, x1, K0, K1)
    >>> res.success, res.R.shape, res.t.shape
    (True, (3, 3), (3,))
"""

from __future__ import annotations

import inspect
import logging
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import cv2
import numpy as np
import torch

from twoview.errors import UsageError

__all__ = [
    "ESTIMATORS",
    "Estimator",
    "EstimatorFailure",
    "EstimatorResult",
    "available_estimators",
    "build",
    "register",
    "requires_checkpoint",
    "to_numpy",
]

log = logging.getLogger(__name__)

_WARNED: set[tuple[str, str]] = set()

ESTIMATORS: dict[str, Callable[..., Estimator]] = {}
"""Registry: estimator name -> factory (a class or a function) taking keyword overrides."""

"""Registry: estimator name -> whether its factory loads a trained checkpoint (``ckpt``)."""


@dataclass
class EstimatorResult:
    """Output of one estimator on one pair (glue-factory's fixed solver dict, as a type).

    Attributes:
        R: (3, 3) float64 rotation with X1 = R X0 + t, or None on failure.
        t: (3,) float64 unit translation direction, or None on failure.
        F: (3, 3) float64 pixel-frame fundamental matrix (x1^T F x0 = 0), or None when the
            estimator does not produce one.
        E: (3, 3) float64 essential matrix (x1n^T E x0n = 0 on K-normalised points), or None.
        inliers: (N,) bool inlier mask or float per-match weights, or None.
        success: False when no pose could be estimated (counts as an infinite error).
        time_s: wall-clock seconds of the call (``time.perf_counter``).
        info: estimator-specific diagnostics, e.g. ``{"reason": ...}`` on failure.
    """

    R: np.ndarray | None = None
    t: np.ndarray | None = None
    F: np.ndarray | None = None
    E: np.ndarray | None = None
    inliers: np.ndarray | None = None
    success: bool = False
    time_s: float = 0.0
    info: dict[str, Any] = field(default_factory=dict)

    @classmethod
    def failure(cls, reason: str, **info: Any) -> EstimatorResult:
        """A failed result carrying ``info["reason"]``."""
        return cls(success=False, info={"reason": reason, **info})


class EstimatorFailure(Exception):
    """Raised inside ``_estimate`` to report an expected failure (e.g. 'E is None')."""


def to_numpy(x: Any, name: str, shape: tuple[int | None, ...]) -> np.ndarray:
    """Convert a tensor / array / list to a float64 numpy array of the given shape.

    Args:
        x: input; torch tensors are detached and moved to CPU.
        name: argument name for error messages.
        shape: expected shape, None for a free dimension.

    Returns:
        float64 C-contiguous array.

    Raises:
        ValueError: on a shape mismatch.
    """
    if isinstance(x, torch.Tensor):
        x = x.detach().cpu().to(torch.float64).numpy()
    a = np.ascontiguousarray(np.asarray(x, dtype=np.float64))
    if a.ndim != len(shape) or any(s is not None and s != d for s, d in zip(shape, a.shape)):
        want = tuple("N" if s is None else s for s in shape)
        raise ValueError(f"{name}: expected shape {want}, got {a.shape}")
    return a


class Estimator:
    """Base class of the relative-pose estimators.

    Subclasses set ``name`` and ``min_matches`` and implement :meth:`_estimate`, which gets
    float64 numpy inputs and returns an :class:`EstimatorResult` (its ``time_s`` is filled
    in here). It may raise :class:`EstimatorFailure`, ``cv2.error`` or a ``LinAlgError`` to
    signal a failure.
    """

    name: str = "base"
    min_matches: int = 5
    reported: tuple[str, ...] = ()
    """Attributes that results tables report (a threshold, a test-time knob); a dotted name
    such as ``"head.iterations"`` reads an attribute of an attribute."""

    def settings(self) -> dict[str, Any]:
        """``{name: value}`` of the :attr:`reported` attributes, keyed by their last part.

        Raises:
            AttributeError: naming the estimator, when a reported attribute is missing.
        """
        out: dict[str, Any] = {}
        for path in self.reported:
            obj: Any = self
            for part in path.split("."):
                if not hasattr(obj, part):
                    raise AttributeError(f"estimator {self.name!r} reports {path!r}, "
                                         "which it does not have")
                obj = getattr(obj, part)
            out[path.rsplit(".", 1)[-1]] = obj
        return out

    def __call__(
        self, x0: Any, x1: Any, K0: Any, K1: Any, tau: Any = None
    ) -> EstimatorResult:
        """Estimate the relative pose of one pair.

        Args:
            x0: (N, 2) pixel coordinates in view 0, numpy or torch.
            x1: (N, 2) matching pixel coordinates in view 1.
            K0: (3, 3) intrinsics of view 0.
            K1: (3, 3) intrinsics of view 1.
            tau: optional (N, C) per-match side features (used by learned estimators).

        Returns:
            EstimatorResult; ``success=False`` (never an exception) for numerical failures.

        Raises:
            ValueError: on malformed shapes (a programming error, not a failure).
        """
        start = time.perf_counter()
        x0 = to_numpy(x0, "x0", (None, 2))
        x1 = to_numpy(x1, "x1", (x0.shape[0], 2))
        K0 = to_numpy(K0, "K0", (3, 3))
        K1 = to_numpy(K1, "K1", (3, 3))
        if tau is not None:
            tau = to_numpy(tau, "tau", (x0.shape[0], None))
        result = self._guarded(x0, x1, K0, K1, tau)
        result.time_s = time.perf_counter() - start
        return result

    def _guarded(
        self, x0: np.ndarray, x1: np.ndarray, K0: np.ndarray, K1: np.ndarray,
        tau: np.ndarray | None,
    ) -> EstimatorResult:
        """Run :meth:`_estimate`, turning expected failures into ``success=False``."""
        n = x0.shape[0]
        if n < self.min_matches:
            return self._too_few(n)
        arrays = (x0, x1, K0, K1) if tau is None else (x0, x1, K0, K1, tau)
        if not all(np.isfinite(a).all() for a in arrays):
            return self._fail("non_finite_input", "non-finite input")
        try:
            result = self._estimate(x0, x1, K0, K1, tau)
        except EstimatorFailure as err:
            return self._fail("failure", str(err))
        except cv2.error as err:
            return self._fail("cv2.error", str(err).strip().splitlines()[-1])
        except (np.linalg.LinAlgError, torch.linalg.LinAlgError) as err:
            return self._fail("LinAlgError", str(err))
        if result.success and not _finite_pose(result):
            return self._fail("non_finite_output", "non-finite R or t")
        return result

    def _fail(self, kind: str, message: str, **info: Any) -> EstimatorResult:
        key = (self.name, kind)
        if key not in _WARNED:
            _WARNED.add(key)
            log.warning("estimator %r: %s (%s); counted as a failure, further %s "
                        "failures are not logged", self.name, kind, message, kind)
        return EstimatorResult.failure(message, kind=kind, **info)

    def _too_few(self, n: int, **info: Any) -> EstimatorResult:
        """The failure of a pair with ``n`` matches, under ``min_matches``."""
        return self._fail("too_few_matches", f"{n} < {self.min_matches} matches", n=n, **info)

    def _estimate(
        self, x0: np.ndarray, x1: np.ndarray, K0: np.ndarray, K1: np.ndarray,
        tau: np.ndarray | None,
    ) -> EstimatorResult:
        """Estimate one pair from float64 inputs; see :meth:`__call__` for shapes."""
        raise NotImplementedError

    def estimate_batch(self, batch: dict[str, Any]) -> list[EstimatorResult]:
        """Estimate every pair of a collated batch, looping over pairs.

        Args:
            batch: ``collate_pairs`` output with ``x0``, ``x1`` (B, M, 2), ``mask`` (B, M)
                bool (optional; all valid when absent), ``K0``, ``K1`` (B, 3, 3) and
                optionally ``tau`` (B, M, C). Padded rows are dropped using ``mask``.

        Returns:
            B results, in batch order; ``inliers`` refer to the valid (masked) matches.
        """
        x0, x1 = batch["x0"], batch["x1"]
        mask = batch.get("mask")
        tau = batch.get("tau")
        out = []
        for i in range(len(x0)):
            keep = slice(None) if mask is None else _as_bool_index(mask[i])
            out.append(self(
                x0[i][keep], x1[i][keep], batch["K0"][i], batch["K1"][i],
                None if tau is None else tau[i][keep],
            ))
        return out

    def __repr__(self) -> str:
        params = ", ".join(f"{k}={v!r}" for k, v in vars(self).items() if not k.startswith("_"))
        return f"{type(self).__name__}({params})"


def _as_bool_index(m: Any) -> Any:
    if isinstance(m, torch.Tensor):
        return m.detach().cpu().bool().numpy()
    return np.asarray(m, dtype=bool)


def _finite_pose(result: EstimatorResult) -> bool:
    return (result.R is not None and result.t is not None
            and bool(np.isfinite(result.R).all()) and bool(np.isfinite(result.t).all()))


def register(name: str) -> Callable[[Callable[..., Estimator]], Callable[..., Estimator]]:
    """Decorator adding a factory (class or function) to :data:`ESTIMATORS` under ``name``.

    A factory with a ``ckpt`` parameter is recorded as one that needs a trained checkpoint
    (see :func:`requires_checkpoint`).

    Raises:
        ValueError: if ``name`` is already registered with a different factory.
    """

    def deco(factory: Callable[..., Estimator]) -> Callable[..., Estimator]:
        if name in ESTIMATORS and ESTIMATORS[name] is not factory:
            raise ValueError(f"estimator {name!r} is already registered")
        ESTIMATORS[name] = factory
        return factory

    return deco


def requires_checkpoint(name: str) -> bool:
    """Whether the registered estimator ``name`` is built from a trained checkpoint (``ckpt``).

    Raises:
        UsageError: unknown name (the message lists the valid names).
    """
    _check_name(name)
    return "ckpt" in inspect.signature(ESTIMATORS[name]).parameters


def _check_name(name: str) -> None:
    if name not in ESTIMATORS:
        raise UsageError(
            f"unknown estimator {name!r}; valid: {', '.join(available_estimators())}"
        )


def available_estimators() -> list[str]:
    """Sorted names of the registered estimators."""
    return sorted(ESTIMATORS)


def build(name: str, **overrides: Any) -> Estimator:
    """Instantiate a registered estimator.

    Args:
        name: a registered name (see :func:`available_estimators`).
        **overrides: constructor arguments, e.g. ``threshold_px=1.0``.

    Returns:
        The estimator.

    Raises:
        UsageError: unknown name (the message lists the valid names), or a setting the
            estimator rejects.
        TypeError: an override the estimator does not accept.
    """
    _check_name(name)
    return ESTIMATORS[name](**overrides)
