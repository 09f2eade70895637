"""Kronecker-structured IHLS for the epipolar constraint (an opt-in fast path).

:func:`ihls_solve_epipolar` solves exactly the problem of
``ihls_solve(gamma[..., None] * design_matrix(x0, x1), ...)`` without forming the
(B, N, 9) design matrix in the iterations. A row is a_n = gamma_n kron(x1h_n, x0h_n), so

    Gamma = sum_n gamma_n^2 w_n (x1h x1h^T) (x) (x0h x0h^T)

and its 36 distinct entries are one (B, 6, N) @ (B, N, 6) product of per-point tables of
the 6 distinct entries of x1h x1h^T (times gamma^2) and of x0h x0h^T, scattered into the
symmetric 9 x 9 (36 multiply-adds per point instead of 81, and no (B, N, 9) A * w). The
residual r / sqrt(eps) = gamma x1h^T F x0h / sqrt(eps) is one bmm with a (B, 9, N) table
(faster on CPU than the 3 x 3 form, which needs three passes).

The per-step eigendecomposition is replaced by one warm-started inverse-iteration step,
f <- Gamma^{-1} f / ||Gamma^{-1} f|| (batched Cholesky). For SPD Gamma it never increases
the Rayleigh quotient f^T Gamma f, so the majorise-minimise descent is kept, and its fixed
points are the eigenvectors of Gamma(f), i.e. the same KKT points. Safeguards: a pair falls
back to the eigh step when the Cholesky fails, the result is not finite or its Rayleigh
quotient is larger than the previous one, and pairs take the eigh step while their relative
KKT residual is above ``INVERSE_START_KKT`` (far from a stationary point one inverse step is
not u_min and may lead to another stationary point); after convergence one eigh checks that
f is the *smallest* eigenvector of Gamma(f), and pairs where it is not continue with eigh
steps. With ``accelerate=True`` the Anderson safeguard compares with the current objective
(see :func:`_accelerated_step`), which needs one residual pass per step instead of two.
"""

from __future__ import annotations

import torch
from torch import Tensor

from twoview.ops._ihls_forward import (
    _AA_MEMORY,
    _TINY,
    FinishedPairs,
    _anderson,
)
from twoview.ops.ihls import (
    _DEGENERATE_RTOL,
    IHLSResult,
    _as_batch_param,
    _canonical_sign,
    _ImplicitIHLS,
    check_start_and_stopping,
)

# the 6 distinct entries (i <= k) of a symmetric 3 x 3, and the index of entry (i, k)
_PAIRS = ((0, 0), (0, 1), (0, 2), (1, 1), (1, 2), (2, 2))
_SYM = [[_PAIRS.index((min(i, k), max(i, k))) for k in range(3)] for i in range(3)]
# Gamma[3i + j, 3k + l] = G6[sym(i, k), sym(j, l)], flattened row-major
_SCATTER = [6 * _SYM[i][k] + _SYM[j][l]
            for i in range(3) for j in range(3) for k in range(3) for l in range(3)]
# an inverse-iteration step may raise the Rayleigh quotient by this fraction of trace(Gamma)
# (rounding of the solve) before the pair falls back to the eigh step
_RQ_SLACK = 1e-13
# Far from a stationary point one inverse-iteration step is not u_min(Gamma(f)) and the
# iterates may drift to another basin than the eigh path's; such pairs take the eigh step
# (1e-5 already changed the stationary point of some test pairs, 1e-6 none).
INVERSE_START_KKT = 1e-6
# relative KKT residual below which a pair starts Anderson extrapolation (as the dense
# path; an earlier start reaches other stationary points than plain IHLS more often)
AA_START_KKT = 1e-5


def _sym6(x: Tensor, dim: int) -> Tensor:
    """The 6 distinct entries of xh xh^T, xh = (x, y, 1), in the order of ``_PAIRS``,
    along ``dim`` (x has its 2 coordinates along that dim)."""
    xs, ys = x.narrow(dim, 0, 1), x.narrow(dim, 1, 1)
    return torch.cat((xs * x, xs, ys * ys, ys, torch.ones_like(xs)), dim)


class _Tables:
    """Per-point tables of one batch (float64), subset with the working set.

    at: (B, 9, N) rows gamma kron(x1h, x0h) / sqrt(eps), for the scaled residual r / sqrt(eps)
    (one bmm per evaluation); s1: (B, 6, N) gamma^2 sym6(x1h x1h^T); s0: (B, N, 6)
    sym6(x0h x0h^T). The per-step (B, ., N) temporaries are written into buffers
    allocated once (``buf``, shared by subsets through their leading rows): allocating
    them anew every step costs page faults comparable to the arithmetic.
    """

    def __init__(self, x0: Tensor, x1: Tensor, gamma: Tensor, eps: Tensor):
        batch, n = gamma.shape
        h0t = x0.new_ones(batch, 3, n)
        h0t[:, :2] = x0.transpose(1, 2)
        g1t = x1.new_empty(batch, 3, n)  # gamma x1h / sqrt(eps)
        g1t[:, 2] = gamma * eps.rsqrt()[:, None]
        torch.mul(x1.transpose(1, 2), g1t[:, 2:], out=g1t[:, :2])
        self.at = (g1t[:, :, None] * h0t[:, None]).view(batch, 9, n)
        self.s1 = _sym6(x1.transpose(1, 2), 1)
        self.s1.mul_(gamma.square()[:, None])
        self.s0 = _sym6(x0, 2)
        self.scatter = torch.tensor(_SCATTER, device=x0.device)
        self.buf = {"s1w": torch.empty_like(self.s1),
                    **{k: torch.empty_like(x0[..., 0]).unsqueeze(1) for k in ("r0", "r1", "q")}}

    def subset(self, keep: Tensor) -> _Tables:
        """The tables of the pairs selected by ``keep`` (a new object)."""
        new = object.__new__(_Tables)
        new.at, new.s1, new.s0 = self.at[keep], self.s1[keep], self.s0[keep]
        new.scatter, new.buf = self.scatter, self.buf
        return new

    def residual(self, f: Tensor, slot: str = "r0") -> Tensor:
        """f (B, 9) -> scaled residuals r / sqrt(eps), (B, 1, N), in buffer ``slot``."""
        return torch.bmm(f[:, None], self.at, out=self.buf[slot][: f.shape[0]])

    def gram(self, weights: Tensor) -> Tensor:
        """weights (B, 1, N) -> Gamma (B, 9, 9)."""
        s1w = torch.mul(self.s1, weights, out=self.buf["s1w"][: weights.shape[0]])
        g6 = torch.bmm(s1w, self.s0)
        return g6.view(-1, 36).index_select(1, self.scatter).view(-1, 9, 9)


class _Robust:
    """Scaled weights (1 + t^2)^((p-2)/2) and objective sums sum (1 + t^2)^(p/2) of scaled
    residuals t = r / sqrt(eps); square roots for a batch-constant p in {0.5, 1, 2}."""

    def __init__(self, p: Tensor):
        first = float(p[0]) if p.numel() else 0.5
        self.special = first if first in (0.5, 1.0, 2.0) and bool((p == first).all()) else None
        self.p = p

    def subset(self, keep: Tensor) -> _Robust:
        new = object.__new__(_Robust)
        new.special, new.p = self.special, self.p[keep]
        return new

    def __call__(self, t: Tensor, tmp: Tensor) -> tuple[Tensor, Tensor]:
        """t (B, 1, N) -> weights (B, 1, N) written over t, objective (B,); ``tmp`` is a
        buffer of at least t's size."""
        s = t.square_()
        if self.special == 2.0:
            obj = s.sum((1, 2)) + s.shape[-1]
            return s.fill_(1.0), obj
        if self.special is not None:
            q = s.add_(1.0).sqrt_()
            if self.special == 1.0:
                obj = q.sum((1, 2))
                return q.reciprocal_(), obj
            q4 = torch.sqrt(q, out=tmp[: q.shape[0]])
            return q.mul_(q4).reciprocal_(), q4.sum((1, 2))
        log1p = s.log1p_()
        obj = torch.exp(log1p * (0.5 * self.p)[:, None, None]).sum((1, 2))
        return log1p.mul_((0.5 * self.p - 1.0)[:, None, None]).exp_(), obj


def _kkt(gram: Tensor, f: Tensor) -> tuple[Tensor, Tensor, Tensor]:
    """(relative KKT residual, Rayleigh quotient f^T Gamma f, trace Gamma), each (B,)."""
    gf = torch.bmm(gram, f[:, :, None])[..., 0]
    lam = (gf * f).sum(-1)
    trace = torch.diagonal(gram, dim1=-2, dim2=-1).sum(-1)
    return (gf - lam[:, None] * f).norm(dim=-1) / trace.clamp_min(_TINY), lam, trace


def _eigh_step(gram: Tensor, f: Tensor) -> Tensor:
    u = torch.linalg.eigh(gram)[1][..., 0]
    return torch.where((u * f).sum(-1, keepdim=True) < 0, -u, u)


def _inverse_step(gram: Tensor, f: Tensor, lam: Tensor, trace: Tensor, kkt: Tensor) -> Tensor:
    """One inverse-iteration step f <- Gamma^{-1} f / ||.|| per pair; the eigh step where
    the Cholesky fails, the result is not finite, the Rayleigh quotient would increase, or
    the relative KKT residual is still above ``INVERSE_START_KKT``."""
    chol, info = torch.linalg.cholesky_ex(gram)
    v = torch.cholesky_solve(f[:, :, None], chol)
    vf_vv = torch.bmm(v.mT, torch.cat((f[:, :, None], v), 2))[:, 0]  # (B, 2)
    vf, vv = vf_vv[:, 0], vf_vv[:, 1]
    # Rayleigh quotient of v: v^T Gamma v / v^T v = v^T f / v^T v (as Gamma v = f)
    good = (info == 0) & (vf <= (lam + _RQ_SLACK * trace) * vv) & (vf > 0)
    good &= kkt <= INVERSE_START_KKT
    f_new = v[..., 0] * vv.rsqrt()[:, None]
    if not bool(good.all()):  # also catches NaN (a NaN comparison is False)
        bad = ~good
        f_new[bad] = _eigh_step(gram[bad], f[bad])
    return f_new


def _iterate(
    tab: _Tables, robust: _Robust, f_init: Tensor, max_iters: int, tol: float,
    accelerate: bool, eigh_only: bool,
) -> tuple[Tensor, Tensor, Tensor, Tensor, Tensor]:
    """The compacting no-autograd loop of :func:`twoview.ops._ihls_forward.iterate_compact`
    on the tables; returns f, Gamma(f), iterations, active (max_iters hit), kkt."""
    batch, device = f_init.shape[0], f_init.device
    outputs = FinishedPairs(f_init, 9)
    idx = torch.arange(batch, device=device)
    f_w = f_init.clone()
    weights, obj = robust(tab.residual(f_w), tab.buf["q"])
    it_w = torch.zeros(batch, dtype=torch.int64, device=device)
    running = torch.ones(batch, dtype=torch.bool, device=device)
    all_running = True
    xs: list[Tensor] = []
    gs: list[Tensor] = []
    for step in range(max_iters + 1):
        gram = tab.gram(weights)
        kkt_w, lam, trace = _kkt(gram, f_w)
        running, all_running, keep, finished = outputs.advance(
            step, max_iters, tol, running, all_running, idx, f_w, gram, kkt_w, it_w)
        if finished:
            break
        if keep is not None:
            f_w, gram, idx, it_w = f_w[keep], gram[keep], idx[keep], it_w[keep]
            kkt_w, lam, trace, obj = kkt_w[keep], lam[keep], trace[keep], obj[keep]
            tab, robust = tab.subset(keep), robust.subset(keep)
            xs, gs = [x[keep] for x in xs], [g[keep] for g in gs]
        if eigh_only:
            f_mm = _eigh_step(gram, f_w)
        else:
            f_mm = _inverse_step(gram, f_w, lam, trace, kkt_w)
        if accelerate:
            f_w, weights, obj = _accelerated_step(f_w, f_mm, obj, kkt_w, xs, gs, tab, robust)
        else:
            f_w = f_mm
            weights, obj = robust(tab.residual(f_w), tab.buf["q"])
        it_w += 1 if all_running else running
    return outputs.result()


def _accelerated_step(
    f: Tensor, f_mm: Tensor, obj: Tensor, kkt: Tensor, xs: list[Tensor], gs: list[Tensor],
    tab: _Tables, robust: _Robust,
) -> tuple[Tensor, Tensor, Tensor]:
    """Safeguarded Anderson step (history updated in place); returns f, weights, objective.

    The extrapolation f_aa is kept when its objective is no larger than that of the current
    iterate f (the safeguard of Henderson & Varadhan's accelerated EM/MM), else the pair
    takes the MM step, whose objective is no larger by the MM property. So the objective
    never increases, and only pairs that reject f_aa need a second residual pass.
    """
    xs.append(f)
    gs.append(f_mm)
    if len(xs) > _AA_MEMORY + 1:
        del xs[0], gs[0]
    use = kkt <= AA_START_KKT
    if len(xs) < 2 or not bool(use.any()):
        return (f_mm, *robust(tab.residual(f_mm), tab.buf["q"]))
    f_aa = _anderson(xs, gs)
    f_aa = torch.where((f_aa * f_mm).sum(-1, keepdim=True) < 0, -f_aa, f_aa)
    use = use & torch.isfinite(f_aa).all(-1)
    f_next = torch.where(use[:, None], f_aa, f_mm)
    weights, obj_next = robust(tab.residual(f_next), tab.buf["q"])
    reject = use & ~(obj_next <= obj)
    if bool(reject.any()):
        w_mm, obj_mm = robust(tab.residual(f_mm, "r1"), tab.buf["q"])
        f_next = torch.where(reject[:, None], f_mm, f_next)
        weights[reject] = w_mm[reject]
        obj_next = torch.where(reject, obj_mm, obj_next)
    return f_next, weights, obj_next


def _solve(
    x0: Tensor, x1: Tensor, gamma: Tensor, p: Tensor, eps: Tensor, f0: Tensor | None,
    max_iters: int, tol: float, accelerate: bool, step: str,
) -> IHLSResult:
    """No-autograd float64 solve with the smallest-eigenvector check; f is canonical."""
    tab = _Tables(x0, x1, gamma, eps)
    if f0 is None:
        f = torch.linalg.eigh(tab.gram(torch.ones_like(gamma[:, None])))[1][..., 0]
    else:
        f = f0 / f0.norm(dim=-1, keepdim=True).clamp_min(_TINY)
    f, gram, iterations, active, kkt = _iterate(tab, _Robust(p), f, max_iters, tol,
                                                accelerate, step == "eigh")
    evals = torch.linalg.eigvalsh(gram)
    if step == "inverse":
        # converged to an eigenvector of Gamma(f) that is not the smallest one: continue
        # from the smallest with eigh steps, within the remaining budget
        lam = (torch.bmm(gram, f[:, :, None])[..., 0] * f).sum(-1)
        wrong = ~active & (lam - evals[:, 0] > 0.5 * (evals[:, 1] - evals[:, 0]))
        if bool(wrong.any()):
            # the step onto the smallest eigenvector counts as one iteration
            budget = max_iters - int(iterations[wrong].max()) - 1
            if budget < 0:
                active[wrong] = True
            else:
                f_w, g_w, it_w, act_w, kkt_w = _iterate(
                    tab.subset(wrong), _Robust(p[wrong]), _eigh_step(gram[wrong], f[wrong]),
                    budget, tol, accelerate, True)
                f[wrong], gram[wrong], kkt[wrong], active[wrong] = f_w, g_w, kkt_w, act_w
                iterations[wrong] += it_w + 1
                evals[wrong] = torch.linalg.eigvalsh(g_w)
    scale = evals.abs().sum(-1).clamp_min(_TINY)
    degenerate = evals[:, 1] <= _DEGENERATE_RTOL * scale
    f = _canonical_sign(f)
    return IHLSResult(f, iterations, ~active & ~degenerate, kkt, degenerate)


def ihls_solve_epipolar(
    x0: Tensor,
    x1: Tensor,
    weights: Tensor | None = None,
    p: float | Tensor = 0.5,
    eps: float | Tensor = 1e-6,
    f0: Tensor | None = None,
    *,
    max_iters: int = 100,
    tol: float = 1e-8,
    accelerate: bool = False,
    step: str = "inverse",
) -> IHLSResult:
    """IHLS on epipolar rows gamma_n kron(x1h_n, x0h_n), without forming the design matrix.

    Same problem, stopping rule, sign convention and implicit backward as
    ``ihls_solve(weights[..., None] * design_matrix(x0, x1), p, eps, f0, ...)`` (row
    [x'x, x'y, x', y'x, y'y, y', x, y, 1], so f is row-major F with x1h^T F x0h = 0), and
    the same stationary point up to the stopping tolerance. Points are used as given:
    normalise them (e.g. Hartley) beforehand. All arithmetic runs in float64.

    Args:
        x0, x1: (B, N, 2) matching points; finite.
        weights: optional (B, N) row weights gamma (zero = padding); ones when None.
        p: exponent in (0, 2], float or tensor of shape () or (B,).
        eps: smoothing > 0, float or tensor of shape () or (B,).
        f0: optional (B, 9) or (B, 3, 3) start; the weighted least-squares solution when
            None. Not differentiated.
        max_iters: maximum number of reweighting steps (>= 0).
        tol: stop when the relative KKT residual is <= tol (as in ``ihls_solve``).
        accelerate: safeguarded Anderson acceleration, as in ``ihls_solve``.
        step: "inverse" (one warm-started inverse-iteration step per iteration with the
            safeguards of the module docstring) or "eigh" (the dense path's eigh step).

    Returns:
        IHLSResult with f (B, 9) in the promoted dtype of x0, x1, weights; differentiable
        with respect to x0, x1, weights, p and eps by the implicit backward.

    Raises:
        ValueError: on wrong shapes or dtypes, non-finite inputs, p outside (0, 2],
            eps <= 0, max_iters < 0, tol < 0 or an unknown ``step``.
    """
    gamma, f0 = _check_epipolar(x0, x1, weights, f0, max_iters, tol, step)
    batch, device = x0.shape[0], x0.device
    p_b = _as_batch_param(p, "p", batch, device)
    eps_b = _as_batch_param(eps, "eps", batch, device)
    if bool((p_b <= 0).any() | (p_b > 2).any()):
        raise ValueError(f"ihls_solve_epipolar: p must lie in (0, 2], got "
                         f"{p_b.detach().cpu().tolist()}")
    if bool((eps_b <= 0).any()):
        raise ValueError(f"ihls_solve_epipolar: eps must be > 0, got "
                         f"{eps_b.detach().cpu().tolist()}")
    dtype = torch.promote_types(torch.promote_types(x0.dtype, x1.dtype), gamma.dtype)
    with torch.no_grad():
        res = _solve(x0.detach().double(), x1.detach().double(), gamma.detach().double(),
                     p_b.detach().double(), eps_b.detach().double(),
                     None if f0 is None else f0.detach().double(), max_iters, tol,
                     accelerate, step)
    f = res.f
    if torch.is_grad_enabled() and any(t.requires_grad for t in (x0, x1, gamma, p_b, eps_b)):
        # the backward needs the design matrix once (one 9 x 9 solve and one VJP)
        ones = torch.ones_like(x0[..., :1])
        h0, h1 = torch.cat((x0, ones), -1).to(dtype), torch.cat((x1, ones), -1).to(dtype)
        A = (h1[..., :, None] * h0[..., None, :]).flatten(-2) * gamma.to(dtype)[..., None]
        f = _ImplicitIHLS.apply(A, p_b, eps_b, f, res.degenerate)
    return res._replace(f=f.to(dtype))


def _check_epipolar(
    x0: Tensor, x1: Tensor, weights: Tensor | None, f0: Tensor | None, max_iters: int,
    tol: float, step: str,
) -> tuple[Tensor, Tensor | None]:
    name = "ihls_solve_epipolar"
    for label, x in (("x0", x0), ("x1", x1)):
        if not isinstance(x, Tensor) or x.ndim != 3 or x.shape[-1] != 2:
            shape = tuple(x.shape) if isinstance(x, Tensor) else type(x).__name__
            raise ValueError(f"{name}: {label} must have shape (B, N, 2), got {shape}")
        if not x.is_floating_point():
            raise ValueError(f"{name}: {label} must be floating point, got {x.dtype}")
        if not bool(torch.isfinite(x).all()):
            raise ValueError(f"{name}: {label} contains non-finite values (NaN or inf)")
    if x0.shape != x1.shape:
        raise ValueError(f"{name}: x0 and x1 must have the same shape, got "
                         f"{tuple(x0.shape)} and {tuple(x1.shape)}")
    batch, n = x0.shape[:2]
    if weights is None:
        weights = torch.ones(batch, n, dtype=x0.dtype, device=x0.device)
    elif not isinstance(weights, Tensor) or weights.shape != (batch, n):
        shape = tuple(weights.shape) if isinstance(weights, Tensor) else type(weights).__name__
        raise ValueError(f"{name}: weights must have shape {(batch, n)}, got {shape}")
    elif not weights.is_floating_point():
        raise ValueError(f"{name}: weights must be floating point, got {weights.dtype}")
    elif not bool(torch.isfinite(weights).all()):
        raise ValueError(f"{name}: weights contain non-finite values (NaN or inf)")
    if f0 is not None and f0.shape == (batch, 3, 3):
        f0 = f0.reshape(batch, 9)
    check_start_and_stopping(name, f0, (batch, 9), max_iters, tol)
    if step not in ("inverse", "eigh"):
        raise ValueError(f"{name}: step must be 'inverse' or 'eigh', got {step!r}")
    return weights, f0
