"""The rows of an IHLS problem, and how the loop builds Gamma = A^T diag(w) A from them.

Two row sets, one interface (``residual`` r / sqrt(eps) of the batch's eps, ``gram``,
``subset``), both float64; :class:`DenseGram` also serves the unrolled (autograd) mode:

* :class:`DenseGram`: a (B, N, d) design matrix. Gamma is one (B, d, N) @ (B, N, d) product.
* :class:`KroneckerGram`: epipolar rows a_n = gamma_n kron(x1h_n, x0h_n) given by their
  points (:class:`EpipolarRows`). As a_n a_n^T = gamma_n^2 (x1h x1h^T) (x) (x0h x0h^T),

      Gamma = sum_n gamma_n^2 w_n (x1h x1h^T) (x) (x0h x0h^T),

  whose 36 distinct entries are one (B, 6, N) @ (B, N, 6) product of per-point tables of
  the 6 distinct entries of gamma^2 x1h x1h^T and of x0h x0h^T, scattered into the
  symmetric 9 x 9 (36 multiply-adds per point instead of 81).
"""

from __future__ import annotations

from typing import Any, NamedTuple

import torch
from torch import Tensor

# the 6 distinct entries (i <= k) of a symmetric 3 x 3, and the index of entry (i, k)
_PAIRS = ((0, 0), (0, 1), (0, 2), (1, 1), (1, 2), (2, 2))
_SYM = [[_PAIRS.index((min(i, k), max(i, k))) for k in range(3)] for i in range(3)]
# Gamma[3i + j, 3k + l] = G6[sym(i, k), sym(j, l)], flattened row-major
_SCATTER = [6 * _SYM[i][k] + _SYM[j][l]
            for i in range(3) for j in range(3) for k in range(3) for l in range(3)]


def _check_floating(what: str, x: Any, fits: bool, shape: str, verb: str) -> None:
    """ValueError naming ``what`` unless ``x`` is a finite floating-point tensor and ``fits``
    (its shape is ``shape``); ``verb`` agrees with ``what`` ("contains" / "contain")."""
    if not fits:
        got = tuple(x.shape) if isinstance(x, Tensor) else type(x).__name__
        raise ValueError(f"{what} must have shape {shape}, got {got}")
    if not x.is_floating_point():
        raise ValueError(f"{what} must be floating point, got {x.dtype}")
    if not all_finite(x):
        raise ValueError(f"{what} {verb} non-finite values (NaN or inf)")


class EpipolarRows(NamedTuple):
    """Epipolar design rows gamma_n kron(x1h_n, x0h_n), given by their points.

    The dense equivalent is ``weights[..., None] * design_matrix(x0, x1)`` (row
    [x'x, x'y, x', y'x, y'y, y', x, y, 1], so f is row-major F with x1h^T F x0h = 0).
    Points are used as given: normalise them (e.g. Hartley) beforehand.

    Attributes:
        x0, x1: (B, N, 2) matching points, finite.
        weights: optional (B, N) row weights gamma (zero = padding); ones when None.
    """

    x0: Tensor
    x1: Tensor
    weights: Tensor | None = None

    def checked(self, name: str) -> EpipolarRows:
        """These rows with ``weights`` filled in; ValueError (prefixed ``name``) on wrong
        shapes or dtypes or non-finite entries."""
        x0, x1, weights = self
        for label, x in (("x0", x0), ("x1", x1)):
            fits = isinstance(x, Tensor) and x.ndim == 3 and x.shape[-1] == 2
            _check_floating(f"{name}: {label}", x, fits, "(B, N, 2)", "contains")
        if x0.shape != x1.shape:
            raise ValueError(f"{name}: x0 and x1 must have the same shape, got "
                             f"{tuple(x0.shape)} and {tuple(x1.shape)}")
        batch, n = x0.shape[:2]
        if weights is None:
            weights = torch.ones(batch, n, dtype=x0.dtype, device=x0.device)
        else:
            fits = isinstance(weights, Tensor) and weights.shape == (batch, n)
            _check_floating(f"{name}: weights", weights, fits, str((batch, n)), "contain")
        return EpipolarRows(x0, x1, weights)

    @property
    def dtype(self) -> torch.dtype:
        """Promoted floating dtype of the points and weights."""
        dtype = torch.promote_types(self.x0.dtype, self.x1.dtype)
        return dtype if self.weights is None else torch.promote_types(dtype, self.weights.dtype)

    def dense(self) -> Tensor:
        """The (B, N, 9) design matrix, differentiable in x0, x1 and weights."""
        dtype = self.dtype
        ones = torch.ones_like(self.x0[..., :1])
        h0 = torch.cat((self.x0, ones), -1).to(dtype)
        h1 = torch.cat((self.x1, ones), -1).to(dtype)
        rows = (h1[..., :, None] * h0[..., None, :]).flatten(-2)
        return rows if self.weights is None else rows * self.weights.to(dtype)[..., None]


class DenseGram:
    """Gamma and scaled residuals of a (B, N, d) design matrix (differentiable).

    Args:
        A: (B, N, d) float64. eps: (B,) float64 smoothing.
    """

    def __init__(self, A: Tensor, eps: Tensor) -> None:
        self.A, self.At = A, A.transpose(1, 2).contiguous()
        self.inv_sqrt_eps = eps.rsqrt()[:, None, None]

    def subset(self, keep: Tensor) -> DenseGram:
        """The rows of the pairs selected by ``keep``, a new object."""
        new = object.__new__(DenseGram)
        new.A, new.At, new.inv_sqrt_eps = self.A[keep], self.At[keep], self.inv_sqrt_eps[keep]
        return new

    def unit_weights(self) -> Tensor:
        """Weights (B, 1, N) of ones: ``gram`` of them is A^T A."""
        return self.A.new_ones(self.A.shape[0], 1, self.A.shape[1])

    def residual(self, f: Tensor) -> Tensor:
        """f (B, d) -> scaled residuals A f / sqrt(eps) as (B, 1, N)."""
        residual = torch.bmm(f.unsqueeze(1), self.At)
        if torch.is_grad_enabled():  # the unrolled mode differentiates in eps
            return residual * self.inv_sqrt_eps
        return residual.mul_(self.inv_sqrt_eps)

    def gram(self, weights: Tensor) -> Tensor:
        """weights (B, 1, N) -> Gamma (B, d, d)."""
        return torch.bmm(self.At * weights, self.A)


def _sym6(x: Tensor) -> Tensor:
    """(B, N, 2) points -> (B, 6, N) the 6 distinct entries of xh xh^T, xh = (x, y, 1), in
    the order of ``_PAIRS`` (written row by row: strided writes along N are slow)."""
    xt = x.transpose(1, 2)
    out = x.new_empty(x.shape[0], 6, x.shape[1])
    torch.mul(xt[:, :1], xt, out=out[:, 0:2])
    out[:, 2] = xt[:, 0]
    torch.mul(xt[:, 1], xt[:, 1], out=out[:, 3])
    out[:, 4] = xt[:, 1]
    out[:, 5] = 1.0
    return out


def all_finite(t: Tensor) -> bool:
    """isfinite(t).all(), by amax/amin (they propagate NaN and carry +-inf): two reductions
    instead of a full boolean temporary."""
    return not t.numel() or bool(torch.isfinite(t.amax()) & torch.isfinite(t.amin()))


class KroneckerGram:
    """Gamma and residuals of epipolar rows from per-point tables (no autograd).

    at: (B, 9, N) the transposed rows gamma kron(x1h, x0h) / sqrt(eps); s1: (B, 6, N) gamma^2
    sym6(x1h x1h^T); s0: (B, N, 6) sym6(x0h x0h^T). The per-step (B, ., N) temporaries
    are written into buffers allocated once and shared by subsets (their leading rows):
    allocating them anew every step adds page faults to the arithmetic.

    Args:
        x0, x1: (B, N, 2) float64 points. gamma: (B, N) float64 row weights.
        eps: (B,) float64 smoothing.
    """

    def __init__(self, x0: Tensor, x1: Tensor, gamma: Tensor, eps: Tensor) -> None:
        batch, n = gamma.shape
        h0t = x0.new_ones(batch, 3, n)
        h0t[:, :2] = x0.transpose(1, 2)
        g1t = x1.new_empty(batch, 3, n)  # gamma x1h / sqrt(eps)
        g1t[:, 2] = gamma * eps.rsqrt()[:, None]
        torch.mul(x1.transpose(1, 2), g1t[:, 2:], out=g1t[:, :2])
        self.at = (g1t[:, :, None] * h0t[:, None]).view(batch, 9, n)
        self.s1 = _sym6(x1).mul_(gamma.square()[:, None])
        self.s0 = _sym6(x0).transpose(1, 2).contiguous()
        self.scatter = torch.tensor(_SCATTER, device=x0.device)
        self.buf_r = x0.new_empty(batch, 1, n)
        self.buf_s1w = torch.empty_like(self.s1)

    def subset(self, keep: Tensor) -> KroneckerGram:
        """The tables of the pairs selected by ``keep``, a new object."""
        new = object.__new__(KroneckerGram)
        new.at, new.s1, new.s0 = self.at[keep], self.s1[keep], self.s0[keep]
        new.scatter, new.buf_r, new.buf_s1w = self.scatter, self.buf_r, self.buf_s1w
        return new

    def unit_weights(self) -> Tensor:
        """Weights (B, 1, N) of ones: ``gram`` of them is A^T A."""
        return self.s0.new_ones(self.s0.shape[0], 1, self.s0.shape[1])

    def residual(self, f: Tensor) -> Tensor:
        """f (B, 9) -> scaled residuals A f / sqrt(eps) as (B, 1, N), in a buffer the next
        call overwrites."""
        return torch.bmm(f.unsqueeze(1), self.at, out=self.buf_r[: f.shape[0]])

    def gram(self, weights: Tensor) -> Tensor:
        """weights (B, 1, N) -> Gamma (B, 9, 9)."""
        s1w = torch.mul(self.s1, weights, out=self.buf_s1w[: weights.shape[0]])
        g6 = torch.bmm(s1w, self.s0)
        return g6.view(-1, 36).index_select(1, self.scatter).view(-1, 9, 9)
