"""Iterative Homogeneous Least Squares (IHLS) with an implicit backward pass.

Solves, per batch element,

    f* = argmin_{||f|| = 1}  sum_n ((A f)_n^2 + eps)^(p/2)

by the majorise-minimise iteration f <- u_min(A^T diag(((A f)^2 + eps)^((p-2)/2)) A).
Rows of ``A`` are assumed to be already scaled by the per-match weights gamma; all-zero
rows are padding and contribute nothing.

One loop (:mod:`twoview.ops._ihls_forward`) runs the iterations for both row sets (a dense
design matrix, or :class:`EpipolarRows`, whose Gamma comes from Kronecker factor tables,
:mod:`twoview.ops._ihls_rows`) and both backward modes (:class:`Backward`). The implicit
backward differentiates the *signed* stationarity condition

    g(f, theta) = (I - f f^T) A^T (w(r) * r) = 0,   r = A f,  w(r) = p (r^2 + eps)^((p-2)/2)

with the implicit function theorem on the tangent space of the unit sphere: one d x d
solve plus one vector-Jacobian product, and nothing from the forward iterations is kept
(:mod:`twoview.ops._ihls_backward`). The formulas live in :mod:`twoview.ops._ihls_robust`.
"""

from __future__ import annotations

from enum import Enum
from typing import NamedTuple

import torch
from torch import Tensor

from twoview.ops._ihls_backward import ImplicitIHLS
from twoview.ops._ihls_forward import iterate, u_min
from twoview.ops._ihls_robust import RobustWeight
from twoview.ops._ihls_rows import DenseGram, EpipolarRows, KroneckerGram, all_finite

# A second-smallest eigenvalue of Gamma below this fraction of trace(Gamma) means the
# minimiser is not unique (too few or collinear rows): the pair is flagged degenerate.
_DEGENERATE_RTOL = 1e-12


class Backward(str, Enum):
    """How the gradient of the solution is computed.

    IMPLICIT: implicit function theorem at the solution; nothing from the iterations is
    stored. UNROLLED: autograd through every iteration (the BPTT ablation), or, with
    ``unroll_depth=K``, through K reweighting steps taken from the detached solution
    (truncated backpropagation; see :func:`ihls_solve`).
    """

    IMPLICIT = "implicit"
    UNROLLED = "unrolled"


class IHLSResult(NamedTuple):
    """Solution and per-pair diagnostics of :func:`ihls_solve`.

    Attributes:
        f: (B, d) unit-norm solution, in the dtype of ``A``.
        iterations: (B,) int64, number of reweighting steps taken per pair.
        converged: (B,) bool; False when the pair hit ``max_iters`` or is degenerate.
        kkt_residual: (B,) float64, ||(I - f f^T) Gamma f|| / trace(Gamma) at the output.
        degenerate: (B,) bool; True when the problem has no unique solution (fewer than
            d - 1 independent non-zero rows, e.g. all-zero weights). Such pairs get a
            zero gradient.
    """

    f: Tensor
    iterations: Tensor
    converged: Tensor
    kkt_residual: Tensor
    degenerate: Tensor


def ihls(
    A: Tensor | EpipolarRows,
    p: float | Tensor = 0.5,
    eps: float | Tensor = 1e-6,
    f0: Tensor | None = None,
    *,
    max_iters: int = 100,
    tol: float = 1e-8,
    backward: Backward | str = Backward.IMPLICIT,
    unroll_depth: int | None = None,
) -> Tensor:
    """Robust homogeneous least squares; returns only the solution. See :func:`ihls_solve`.

    Args:
        A: (B, N, d) weighted design matrix (zero rows are padding), or epipolar rows
            given by their points (:class:`EpipolarRows`, d = 9).
        p: robustness exponent in (0, 2], float or tensor of shape () or (B,).
        eps: smoothing > 0, float or tensor of shape () or (B,).
        f0: optional (B, d) initial solution; weighted least squares when None.
        max_iters: maximum number of reweighting steps.
        tol: convergence threshold on the relative KKT residual.
        backward: :class:`Backward` (or its value): "implicit" (IFT, memory independent of
            iterations) or "unrolled" (BPTT).
        unroll_depth: unrolled only: backpropagate through this many steps (None: all).

    Returns:
        f: (B, d) unit-norm solution, dtype of ``A``.
    """
    return ihls_solve(A, p, eps, f0, max_iters=max_iters, tol=tol, backward=backward,
                      unroll_depth=unroll_depth).f


def ihls_solve(
    A: Tensor | EpipolarRows,
    p: float | Tensor = 0.5,
    eps: float | Tensor = 1e-6,
    f0: Tensor | None = None,
    *,
    max_iters: int = 100,
    tol: float = 1e-8,
    backward: Backward | str = Backward.IMPLICIT,
    unroll_depth: int | None = None,
) -> IHLSResult:
    """Robust homogeneous least squares with per-pair diagnostics.

    Minimises sum_n ((A f)_n^2 + eps)^(p/2) subject to ||f|| = 1, independently for each
    batch element. All arithmetic runs in float64; the output is cast back to ``A.dtype``.
    The sign of ``f`` is fixed so that its largest-magnitude entry is positive.

    Epipolar rows passed as :class:`EpipolarRows` give the same problem as their dense
    design matrix ``EpipolarRows.dense()``; the forward iterations then build Gamma from
    per-point Kronecker factor tables (see :mod:`twoview.ops._ihls_rows`), and the implicit
    backward forms the design matrix once. The unrolled mode always uses the dense rows.

    Args:
        A: (B, N, d) design matrix whose rows are already scaled by the weights; all-zero
            rows are padding. Any floating dtype; must be finite. Or :class:`EpipolarRows`
            (x0, x1 (B, N, 2), weights (B, N)), differentiable in all three.
        p: exponent in (0, 2], float or tensor of shape () or (B,); differentiable.
        eps: smoothing > 0, float or tensor of shape () or (B,); differentiable.
        f0: optional (B, d) starting point (need not be normalised). When None the
            least-squares solution u_min(A^T A) is used. Not differentiated.
        max_iters: maximum number of reweighting steps (>= 0).
        tol: a pair stops when ||(I - f f^T) Gamma(f) f|| / trace(Gamma(f)) <= tol.
        backward: :class:`Backward` or its value: "implicit" (implicit function theorem,
            nothing from the iterations is stored) or "unrolled" (autograd through every
            iteration, the BPTT baseline).
        unroll_depth: with ``backward="unrolled"`` only. None: autograd records every
            iteration. K >= 1: truncated backpropagation; the solve runs as without
            autograd, then K more reweighting steps from its detached solution are recorded,
            and their output is returned (without autograd, the solve's). At a fixed point
            those steps do not move ``f`` (to within the convergence tolerance); their
            gradient is the K-term truncation of the Neumann series of the implicit one, so
            it tends to the implicit gradient as K grows where the iteration contracts.
            Memory grows with K, not with the iterations of the solve. The diagnostics are
            those of the solve.

    Returns:
        IHLSResult with f (B, d), iterations (B,), converged (B,), kkt_residual (B,),
        degenerate (B,).

    Raises:
        ValueError: on wrong shapes, non-finite ``A`` (points, weights) or ``f0``, p outside
            (0, 2], eps <= 0, an unknown ``backward``, or an ``unroll_depth`` that is not a
            positive integer or comes without ``backward="unrolled"``.
    """
    mode = _backward_mode(backward)
    _check_unroll_depth(unroll_depth, mode)
    if isinstance(A, EpipolarRows):
        A = A.checked("ihls")
        batch, dim, dtype, device = A.x0.shape[0], 9, A.dtype, A.x0.device
    else:
        _check_design(A)
        batch, _, dim = A.shape
        dtype, device = A.dtype, A.device
    _check_start_and_stopping("ihls", f0, (batch, dim), max_iters, tol)
    p_b = _as_batch_param(p, "p", batch, device)
    eps_b = _as_batch_param(eps, "eps", batch, device)
    if bool((p_b <= 0).any() | (p_b > 2).any()):
        raise ValueError(f"ihls: p must lie in (0, 2], got {p_b.detach().cpu().tolist()}")
    if bool((eps_b <= 0).any()):
        raise ValueError(f"ihls: eps must be > 0, got {eps_b.detach().cpu().tolist()}")

    if mode is Backward.UNROLLED:
        dense = A.dense() if isinstance(A, EpipolarRows) else A
        rows = DenseGram(dense.double(), eps_b.double())
        if unroll_depth is None:
            f64, diag = _solve(rows, p_b.double(), f0, max_iters, tol)
            return diag._replace(f=f64.to(dtype))
        with torch.no_grad():
            solved, diag = _solve(DenseGram(dense.detach().double(), eps_b.detach().double()),
                                  p_b.detach().double(), f0, max_iters, tol)
        if torch.is_grad_enabled() and any(t.requires_grad for t in (dense, p_b, eps_b)):
            solved = _unroll_from(rows, p_b.double(), solved, unroll_depth)
        return diag._replace(f=solved.to(dtype))
    with torch.no_grad():
        eps64 = eps_b.detach().double()
        if isinstance(A, EpipolarRows):
            rows = KroneckerGram(*(t.detach().double() for t in A), eps64)
        else:
            rows = DenseGram(A.detach().double(), eps64)
        f64, diag = _solve(rows, p_b.detach().double(), f0, max_iters, tol)
    inputs = (*A, p_b, eps_b) if isinstance(A, EpipolarRows) else (A, p_b, eps_b)
    if torch.is_grad_enabled() and any(t.requires_grad for t in inputs):
        dense = A.dense() if isinstance(A, EpipolarRows) else A
        f64 = ImplicitIHLS.apply(dense, p_b, eps_b, f64, diag.degenerate)
    return diag._replace(f=f64.to(dtype))


def _backward_mode(backward: Backward | str) -> Backward:
    try:
        return Backward(backward)
    except ValueError:
        raise ValueError(f"ihls: backward must be 'implicit' or 'unrolled', got {backward!r}") \
            from None


def _check_unroll_depth(unroll_depth: int | None, mode: Backward) -> None:
    if unroll_depth is None:
        return
    if isinstance(unroll_depth, bool) or not isinstance(unroll_depth, int) or unroll_depth < 1:
        raise ValueError(f"ihls: unroll_depth must be a positive integer or None, got "
                         f"{unroll_depth!r}")
    if mode is not Backward.UNROLLED:
        raise ValueError(f"ihls: unroll_depth={unroll_depth} needs backward='unrolled', got "
                         f"{mode.value!r}")


def _unroll_from(rows: DenseGram, p: Tensor, solved: Tensor, depth: int) -> Tensor:
    """``depth`` recorded reweighting steps from the detached (B, d) solution, every pair
    taking all of them (no stopping test); canonical sign, (B, d) float64."""
    # tol = -1: no relative KKT residual is below it, so no pair stops before ``depth``
    f, *_ = iterate(rows, RobustWeight(p), solved.detach(), depth, -1.0)
    return _canonical_sign(f)


def _check_design(A: Tensor) -> None:
    if not isinstance(A, Tensor) or A.ndim != 3:
        shape = tuple(A.shape) if isinstance(A, Tensor) else type(A).__name__
        raise ValueError(f"ihls: A must have shape (B, N, d), got {shape}")
    if not A.is_floating_point():
        raise ValueError(f"ihls: A must be floating point, got {A.dtype}")
    if A.shape[-1] < 2:
        raise ValueError(f"ihls: A must have d >= 2 columns, got shape {tuple(A.shape)}")
    if not all_finite(A):
        raise ValueError("ihls: A contains non-finite values (NaN or inf)")


def _check_start_and_stopping(
    name: str, f0: Tensor | None, shape: tuple[int, int], max_iters: int, tol: float
) -> None:
    """ValueError naming ``name`` unless f0 (if given) is finite with ``shape``, max_iters
    >= 0 and tol >= 0."""
    if f0 is not None:
        if f0.shape != shape:
            raise ValueError(f"{name}: f0 must have shape {shape}, got {tuple(f0.shape)}")
        if not bool(torch.isfinite(f0).all()):
            raise ValueError(f"{name}: f0 contains non-finite values (NaN or inf)")
    if max_iters < 0:
        raise ValueError(f"{name}: max_iters must be >= 0, got {max_iters}")
    if tol < 0:
        raise ValueError(f"{name}: tol must be >= 0, got {tol}")


def _as_batch_param(value: float | Tensor, name: str, batch: int, device) -> Tensor:
    """Broadcast a float, () or (B,) parameter to (B,); autograd sums the expansion back."""
    if not isinstance(value, Tensor):
        value = torch.tensor(float(value), dtype=torch.float64, device=device)
    if value.ndim == 0:
        return value.expand(batch)
    if value.shape != (batch,):
        raise ValueError(f"ihls: {name} must be a float or have shape () or ({batch},), "
                         f"got {tuple(value.shape)}")
    if not bool(torch.isfinite(value).all()):
        raise ValueError(f"ihls: {name} contains non-finite values")
    return value


def _canonical_sign(f: Tensor) -> Tensor:
    """Make the largest-magnitude entry of each row positive."""
    idx = f.detach().abs().argmax(-1, keepdim=True)
    sign = torch.where(f.detach().gather(-1, idx) < 0, -1.0, 1.0).to(f.dtype)
    return f * sign


def _solve(
    rows: DenseGram | KroneckerGram, p: Tensor, f0: Tensor | None, max_iters: int,
    tol: float,
) -> tuple[Tensor, IHLSResult]:
    """The float64 solve from the least-squares start (or ``f0``), with the diagnostics;
    differentiable when autograd records (the unrolled mode)."""
    if f0 is None:
        f = u_min(rows.gram(rows.unit_weights()))
    else:
        f = f0.detach().to(torch.float64)
        f = f / f.norm(dim=-1, keepdim=True).clamp_min(torch.finfo(torch.float64).tiny)
    f, gram, iterations, active, kkt = iterate(rows, RobustWeight(p), f, max_iters, tol)
    with torch.no_grad():
        evals = torch.linalg.eigvalsh(gram.detach())
        scale = evals.abs().sum(-1).clamp_min(torch.finfo(torch.float64).tiny)
        degenerate = evals[:, 1] <= _DEGENERATE_RTOL * scale
    f = _canonical_sign(f)
    converged = ~active & ~degenerate
    return f, IHLSResult(f, iterations, converged, kkt, degenerate)
