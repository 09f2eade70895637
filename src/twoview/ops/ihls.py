"""Iterative Homogeneous Least Squares (IHLS) with an implicit backward pass.

Solves, per batch element,

    f* = argmin_{||f|| = 1}  sum_n ((A f)_n^2 + eps)^(p/2)

by the majorise-minimise iteration f <- u_min(A^T diag(((A f)^2 + eps)^((p-2)/2)) A).
Rows of ``A`` are assumed to be already scaled by the per-match weights gamma; all-zero
rows are padding and contribute nothing.

The implicit backward differentiates the *signed* stationarity condition

    g(f, theta) = (I - f f^T) A^T (w(r) * r) = 0,   r = A f,  w(r) = p (r^2 + eps)^((p-2)/2)

with the implicit function theorem on the tangent space of the unit sphere: one d x d
solve plus one vector-Jacobian product, and nothing from the forward iterations is kept.
"""

from __future__ import annotations

from typing import Literal, NamedTuple

import torch
from torch import Tensor

from twoview.ops._ihls_backward import implicit_vjp, robust_weights
from twoview.ops._ihls_forward import iterate_compact, relative_kkt, u_min

Backward = Literal["implicit", "unrolled"]
Accelerate = bool | Literal["anderson", "newton"]
_ACCELERATE = (False, True, "anderson", "newton")

# A second-smallest eigenvalue of Gamma below this fraction of trace(Gamma) means the
# minimiser is not unique (too few or collinear rows): the pair is flagged degenerate.
_DEGENERATE_RTOL = 1e-12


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
    A: Tensor,
    p: float | Tensor = 0.5,
    eps: float | Tensor = 1e-6,
    f0: Tensor | None = None,
    *,
    max_iters: int = 100,
    tol: float = 1e-8,
    backward: Backward = "implicit",
    accelerate: Accelerate = False,
) -> Tensor:
    """Robust homogeneous least squares; returns only the solution. See :func:`ihls_solve`.

    Args:
        A: (B, N, d) weighted design matrix, zero rows are padding.
        p: robustness exponent in (0, 2], float or tensor of shape () or (B,).
        eps: smoothing > 0, float or tensor of shape () or (B,).
        f0: optional (B, d) initial solution; weighted least squares when None.
        max_iters: maximum number of reweighting steps.
        tol: convergence threshold on the relative KKT residual.
        backward: "implicit" (IFT, memory independent of iterations) or "unrolled" (BPTT).
        accelerate: False, True / "anderson" or "newton"; see :func:`ihls_solve`.

    Returns:
        f: (B, d) unit-norm solution, dtype of ``A``.
    """
    return ihls_solve(A, p, eps, f0, max_iters=max_iters, tol=tol, backward=backward,
                      accelerate=accelerate).f


def ihls_solve(
    A: Tensor,
    p: float | Tensor = 0.5,
    eps: float | Tensor = 1e-6,
    f0: Tensor | None = None,
    *,
    max_iters: int = 100,
    tol: float = 1e-8,
    backward: Backward = "implicit",
    accelerate: Accelerate = False,
) -> IHLSResult:
    """Robust homogeneous least squares with per-pair diagnostics.

    Minimises sum_n ((A f)_n^2 + eps)^(p/2) subject to ||f|| = 1, independently for each
    batch element. All arithmetic runs in float64; the output is cast back to ``A.dtype``.
    The sign of ``f`` is fixed so that its largest-magnitude entry is positive.

    Args:
        A: (B, N, d) design matrix whose rows are already scaled by the weights; all-zero
            rows are padding. Any floating dtype; must be finite.
        p: exponent in (0, 2], float or tensor of shape () or (B,); differentiable.
        eps: smoothing > 0, float or tensor of shape () or (B,); differentiable.
        f0: optional (B, d) starting point (need not be normalised). When None the
            least-squares solution u_min(A^T A) is used. Not differentiated.
        max_iters: maximum number of reweighting steps (>= 0).
        tol: a pair stops when ||(I - f f^T) Gamma(f) f|| / trace(Gamma(f)) <= tol.
        backward: "implicit" (implicit function theorem, nothing from the iterations is
            stored) or "unrolled" (autograd through every iteration, the BPTT baseline).
        accelerate: opt-in acceleration of the reweighting steps, implicit backward only;
            the convergence test is unchanged and the objective still decreases
            monotonically (each accelerated candidate is kept only when its objective is
            no larger than the plain step's).
            True or "anderson": once a pair's relative KKT residual is below 1e-5 each
            step also tries an Anderson extrapolation of the last iterates; typically 2-3x
            fewer iterations, but in flat, nonconvex regions it may stop at a different
            stationary point than plain IHLS (see :mod:`twoview.ops._ihls_forward`).
            "newton": a pair follows the plain iterates until they are in the linear
            regime of a minimum (relative KKT residual below 1e-4, steady MM steps), then
            takes safeguarded Riemannian Newton steps where the tangent Hessian is positive
            definite (see :mod:`twoview.ops._ihls_newton`): the same minima as plain IHLS
            on the tested problems, converging quadratically to them instead of linearly.

    Returns:
        IHLSResult with f (B, d), iterations (B,), converged (B,), kkt_residual (B,),
        degenerate (B,).

    Raises:
        ValueError: on wrong shapes, non-finite ``A`` or ``f0``, p outside (0, 2],
            eps <= 0, an unknown ``backward`` or ``accelerate``, or ``accelerate`` with
            "unrolled".
    """
    batch, dim = _check_inputs(A, f0, max_iters, tol, backward)
    if not isinstance(accelerate, (bool, str)) or accelerate not in _ACCELERATE:
        raise ValueError(f"ihls: accelerate must be one of {_ACCELERATE}, got {accelerate!r}")
    if accelerate and backward == "unrolled":
        raise ValueError(f"ihls: accelerate={accelerate!r} needs backward='implicit'")
    p_b = _as_batch_param(p, "p", batch, A.device)
    eps_b = _as_batch_param(eps, "eps", batch, A.device)
    if bool((p_b <= 0).any() | (p_b > 2).any()):
        raise ValueError(f"ihls: p must lie in (0, 2], got {p_b.detach().cpu().tolist()}")
    if bool((eps_b <= 0).any()):
        raise ValueError(f"ihls: eps must be > 0, got {eps_b.detach().cpu().tolist()}")

    if backward == "unrolled":
        f64, diag = _iterate(A.double(), p_b.double(), eps_b.double(), f0, max_iters, tol,
                             accelerate)
    else:
        with torch.no_grad():
            f64, diag = _iterate(
                A.detach().double(), p_b.detach().double(), eps_b.detach().double(),
                f0, max_iters, tol, accelerate,
            )
        if torch.is_grad_enabled() and (A.requires_grad or p_b.requires_grad
                                        or eps_b.requires_grad):
            f64 = _ImplicitIHLS.apply(A, p_b, eps_b, f64, diag.degenerate)
    return diag._replace(f=f64.to(A.dtype))


def _check_inputs(
    A: Tensor, f0: Tensor | None, max_iters: int, tol: float, backward: str
) -> tuple[int, int]:
    if not isinstance(A, Tensor) or A.ndim != 3:
        shape = tuple(A.shape) if isinstance(A, Tensor) else type(A).__name__
        raise ValueError(f"ihls: A must have shape (B, N, d), got {shape}")
    if not A.is_floating_point():
        raise ValueError(f"ihls: A must be floating point, got {A.dtype}")
    batch, _, dim = A.shape
    if dim < 2:
        raise ValueError(f"ihls: A must have d >= 2 columns, got shape {tuple(A.shape)}")
    # amax/amin propagate NaN and carry +-inf: the same test as isfinite(A).all() in two
    # reductions instead of a full boolean temporary (a few ms at the benchmark size)
    if A.numel() and not bool(torch.isfinite(A.amax()) & torch.isfinite(A.amin())):
        raise ValueError("ihls: A contains non-finite values (NaN or inf)")
    check_start_and_stopping("ihls", f0, (batch, dim), max_iters, tol)
    if backward not in ("implicit", "unrolled"):
        raise ValueError(f"ihls: backward must be 'implicit' or 'unrolled', got {backward!r}")
    return batch, dim


def check_start_and_stopping(
    name: str, f0: Tensor | None, shape: tuple[int, int], max_iters: int, tol: float
) -> None:
    """ValueError naming ``name`` unless f0 (if given) is finite with ``shape``, max_iters
    >= 0 and tol >= 0 (the checks every IHLS entry point shares)."""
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


def _align(f_new: Tensor, f_ref: Tensor) -> Tensor:
    """Flip f_new so that f_new . f_ref >= 0 (keeps the iterates continuous)."""
    sign = torch.where((f_new * f_ref).sum(-1, keepdim=True) < 0, -1.0, 1.0)
    return f_new * sign.to(f_new.dtype).detach()


def _canonical_sign(f: Tensor) -> Tensor:
    """Make the largest-magnitude entry of each row positive."""
    idx = f.detach().abs().argmax(-1, keepdim=True)
    sign = torch.where(f.detach().gather(-1, idx) < 0, -1.0, 1.0).to(f.dtype)
    return f * sign


def _initial(A: Tensor, f0: Tensor | None) -> Tensor:
    if f0 is None:
        return u_min(A.mT @ A)[0]
    f = f0.to(A.dtype)
    return f / f.norm(dim=-1, keepdim=True).clamp_min(torch.finfo(A.dtype).tiny)


def _gram(A: Tensor, f: Tensor, p: Tensor, eps: Tensor) -> Tensor:
    """Gamma = A^T diag(w(A f)) A, shape (B, d, d)."""
    weights = robust_weights(torch.einsum("bnd,bd->bn", A, f), p, eps)
    return torch.einsum("bnd,bn,bne->bde", A, weights, A)


def _finish(
    f: Tensor, gram: Tensor, iterations: Tensor, active: Tensor, kkt: Tensor
) -> tuple[Tensor, IHLSResult]:
    with torch.no_grad():
        evals = torch.linalg.eigvalsh(gram.detach())
        scale = evals.abs().sum(-1).clamp_min(torch.finfo(torch.float64).tiny)
        degenerate = evals[:, 1] <= _DEGENERATE_RTOL * scale
    f = _canonical_sign(f)
    converged = ~active & ~degenerate
    return f, IHLSResult(f, iterations, converged, kkt, degenerate)


def _iterate(
    A: Tensor, p: Tensor, eps: Tensor, f0: Tensor | None, max_iters: int, tol: float,
    accelerate: Accelerate = False,
) -> tuple[Tensor, IHLSResult]:
    """Forward iterations in float64, differentiable (the unrolled mode).

    Converged pairs are frozen with ``torch.where`` so the graph stays dense.
    """
    if not torch.is_grad_enabled() or not (A.requires_grad or p.requires_grad
                                           or eps.requires_grad):
        f, gram, iterations, active, kkt = iterate_compact(
            A, p, eps, _initial(A, f0), max_iters, tol, accelerate)
        return _finish(f, gram, iterations, active, kkt)
    batch = A.shape[0]
    f = _initial(A, f0)
    iterations = torch.zeros(batch, dtype=torch.int64, device=A.device)
    active = torch.ones(batch, dtype=torch.bool, device=A.device)
    kkt = torch.full((batch,), float("inf"), dtype=torch.float64, device=A.device)
    for step in range(max_iters + 1):
        gram = _gram(A, f, p, eps)
        with torch.no_grad():
            kkt = torch.where(active, relative_kkt(gram.detach(), f.detach()), kkt)
            active = active & (kkt > tol)
            if step == max_iters or not bool(active.any()):
                break
        f_new, _ = u_min(gram)
        f = torch.where(active[:, None], _align(f_new, f), f)
        iterations = iterations + active.long()
    return _finish(f, gram, iterations, active, kkt)


class _ImplicitIHLS(torch.autograd.Function):
    """Attaches the implicit-function-theorem gradient to a converged solution.

    Forward is the identity on the (already computed) float64 solution; only A, p, eps
    and f* are saved, so memory does not depend on the number of forward iterations.
    """

    @staticmethod
    def forward(ctx, A: Tensor, p: Tensor, eps: Tensor, f_star: Tensor,
                degenerate: Tensor) -> Tensor:
        ctx.save_for_backward(A, p, eps, f_star, degenerate)
        ctx.input_dtypes = (A.dtype, p.dtype, eps.dtype)
        return f_star.clone()

    @staticmethod
    def backward(ctx, grad_f: Tensor):
        A, p, eps, f_star, degenerate = ctx.saved_tensors
        grad_A, grad_p, grad_eps = implicit_vjp(
            A.double(), p.double(), eps.double(), f_star, grad_f.double(), degenerate,
            need=ctx.needs_input_grad[:3],
        )
        a_dtype, p_dtype, eps_dtype = ctx.input_dtypes
        return (
            None if grad_A is None else grad_A.to(a_dtype),
            None if grad_p is None else grad_p.to(p_dtype),
            None if grad_eps is None else grad_eps.to(eps_dtype),
            None,
            None,
        )
