"""No-autograd forward iterations of IHLS (see :mod:`twoview.ops.ihls`).

Two pieces live here:

* the compacting iteration loop used whenever no gradient flows through the iterations
  (the implicit backward and inference), and
* the optional safeguarded Anderson acceleration of the majorise-minimise (MM) map.

The loop also runs the safeguarded Newton tail of :mod:`twoview.ops._ihls_newton`.

Safeguard. Every accelerated step evaluates two candidates with one pass over ``A``: the
plain MM step f_mm = u_min(Gamma(f_k)) and the Anderson extrapolation f_aa. f_aa is taken
only when its robust objective sum((1 + r^2/eps)^(p/2)) is no larger than that of f_mm,
and MM guarantees objective(f_mm) <= objective(f_k), so the accelerated iteration keeps
the monotone descent of plain IHLS. Extrapolation starts only once a pair's relative KKT
residual is below ``_AA_START_KKT`` (in the basin of a minimum), which keeps the early,
global phase identical to plain IHLS. Convergence is tested exactly as without it.
"""

from __future__ import annotations

import torch
from torch import Tensor

# Anderson memory (number of secant pairs) and the relative KKT residual below which a
# pair starts extrapolating; before that its iterates are the plain MM iterates.
_AA_MEMORY = 2
_AA_START_KKT = 1e-5
# Relative Tikhonov regularisation of the small Anderson least-squares problem.
_AA_REG = 1e-10

_TINY = torch.finfo(torch.float64).tiny


def u_min(gram: Tensor) -> tuple[Tensor, Tensor]:
    """Eigenvector of the smallest eigenvalue and all eigenvalues of a (B, d, d) SPD matrix."""
    evals, evecs = torch.linalg.eigh(gram)
    return evecs[..., 0], evals


def relative_kkt(gram: Tensor, f: Tensor) -> Tensor:
    """||(I - f f^T) Gamma f|| / trace(Gamma), shape (B,)."""
    gf = (gram @ f[..., None])[..., 0]
    tangent = gf - (gf * f).sum(-1, keepdim=True) * f
    trace = torch.diagonal(gram, dim1=-2, dim2=-1).sum(-1)
    return tangent.norm(dim=-1) / trace.clamp_min(_TINY)


class _Weights:
    """Scaled IRLS weights (1 + r^2/eps)^((p-2)/2) and objective terms (1 + r^2/eps)^(p/2).

    For a batch-constant p in {0.5, 1, 2} square roots replace log1p/exp (about 1.3x
    faster and equal to rounding); any other p uses the log1p/exp form of
    :func:`twoview.ops._ihls_backward.robust_weights`.
    """

    def __init__(self, p: Tensor, eps: Tensor):
        first = float(p[0]) if p.numel() else 0.5
        self.special = first if first in (0.5, 1.0, 2.0) and bool((p == first).all()) else None
        self.half_exp = ((p - 2.0) * 0.5)[:, None, None]
        self.half_p = (p * 0.5)[:, None, None]
        self.inv_eps = (1.0 / eps)[:, None, None]

    def compact(self, keep: Tensor) -> None:
        self.half_exp, self.half_p = self.half_exp[keep], self.half_p[keep]
        self.inv_eps = self.inv_eps[keep]

    def select(self, rows: Tensor) -> _Weights:
        """The weights of the pairs ``rows`` (index or mask), as a new object."""
        new = object.__new__(_Weights)
        new.special = self.special
        new.half_exp, new.half_p = self.half_exp[rows], self.half_p[rows]
        new.inv_eps = self.inv_eps[rows]
        return new

    def objective(self, residual: Tensor) -> Tensor:
        """residual (B, c, N) -> objective sums (B, c); keeps (1 + s)^(1/2) for p = 0.5.

        Call :meth:`chosen_weights` with the same residual values (any subset of rows)
        afterwards; ``residual`` is overwritten.
        """
        s = residual.square_().mul_(self.inv_eps)
        if self.special == 2.0:
            return s.sum(-1) + s.shape[-1]
        if self.special is not None:
            q = s.add_(1.0).sqrt_()
            return (q if self.special == 1.0 else q.sqrt()).sum(-1)
        return torch.exp(torch.log1p(s) * self.half_p).sum(-1)

    def chosen_weights(self, state: Tensor) -> Tensor:
        """Weights from rows of the tensor :meth:`objective` overwrote, (B, 1, N)."""
        if self.special == 2.0:
            return torch.ones_like(state)
        if self.special is not None:  # state holds (1 + s)^(1/2)
            if self.special == 1.0:
                return state.reciprocal()
            return state.sqrt().mul_(state).reciprocal_()
        return state.log1p().mul_(self.half_exp).exp_()  # state holds s

    def __call__(self, residual: Tensor, objective: bool) -> tuple[Tensor, Tensor | None]:
        """residual (B, c, N) -> weights (B, c, N), objective sums (B, c) or None."""
        s = residual.square_().mul_(self.inv_eps)  # r^2 / eps, in place
        if self.special == 2.0:
            return torch.ones_like(s), (s.sum(-1) + s.shape[-1]) if objective else None
        if self.special is not None:
            q = s.add_(1.0).sqrt_()  # (1 + s)^(1/2)
            if self.special == 1.0:
                obj = q.sum(-1) if objective else None
                return q.reciprocal_(), obj
            q4 = q.sqrt()  # (1 + s)^(1/4)
            obj = q4.sum(-1) if objective else None
            return q.mul_(q4).reciprocal_(), obj
        log1p = s.log1p_()
        obj = torch.exp(log1p * self.half_p).sum(-1) if objective else None
        return log1p.mul_(self.half_exp).exp_(), obj


def _anderson(xs: list[Tensor], gs: list[Tensor]) -> Tensor:
    """Anderson extrapolation from iterates xs and their MM images gs (each (B, d)).

    Minimises ||r_k - dR gamma|| over the secant differences of the residuals r = g - x
    and returns g_k - dG gamma, normalised to the sphere.
    """
    res = torch.stack([g - x for g, x in zip(gs, xs)], -1)  # (B, d, m + 1)
    d_res = res[..., 1:] - res[..., :-1]
    g_mat = torch.stack(gs, -1)
    d_g = g_mat[..., 1:] - g_mat[..., :-1]
    normal = d_res.mT @ d_res
    scale = torch.diagonal(normal, dim1=-2, dim2=-1).sum(-1)
    eye = torch.eye(normal.shape[-1], dtype=normal.dtype, device=normal.device)
    normal = normal + (_AA_REG * scale + _TINY)[:, None, None] * eye
    gamma = torch.linalg.solve(normal, d_res.mT @ res[..., -1:])
    f = gs[-1] - (d_g @ gamma)[..., 0]
    return f / f.norm(dim=-1, keepdim=True).clamp_min(_TINY)


class FinishedPairs:
    """Per-pair outputs of the compacting loops, written as each pair finishes.

    Args:
        f_init: (B, d) start (also the output of a pair that never runs).
        dim: d.
    """

    def __init__(self, f_init: Tensor, dim: int) -> None:
        batch, device = f_init.shape[0], f_init.device
        self.f = f_init.clone()
        self.gram = f_init.new_zeros(batch, dim, dim)
        self.iterations = torch.zeros(batch, dtype=torch.int64, device=device)
        self.kkt = torch.full((batch,), float("inf"), dtype=torch.float64, device=device)
        self.active = torch.ones(batch, dtype=torch.bool, device=device)

    def retire(self, done: Tensor, idx: Tensor, f: Tensor, gram: Tensor, kkt: Tensor,
               iterations: Tensor, tol: float) -> None:
        """Write the working-set pairs where ``done`` (W,) is True; ``idx`` (W,) maps the
        working set to the batch. ``active`` stays True where the pair did not converge."""
        out = idx[done]
        self.f[out], self.gram[out] = f[done], gram[done]
        self.kkt[out], self.iterations[out] = kkt[done], iterations[done]
        self.active[out] = kkt[done] > tol

    def result(self) -> tuple[Tensor, Tensor, Tensor, Tensor, Tensor]:
        """f (B, d), Gamma(f) (B, d, d), iterations (B,), active (B,), kkt (B,)."""
        return self.f, self.gram, self.iterations, self.active, self.kkt

    def advance(
        self, step: int, max_iters: int, tol: float, running: Tensor, all_running: bool,
        idx: Tensor, f: Tensor, gram: Tensor, kkt: Tensor, iterations: Tensor,
    ) -> tuple[Tensor, bool, Tensor | None, bool]:
        """Retire the working-set pairs that finish at this step (converged, or out of steps).

        The bookkeeping shared by the compacting loops. ``running`` (W,) marks the pairs of
        the working set still iterating (all of them when ``all_running``).

        Returns:
            running, all_running: the updated flags.
            keep: None, or the (W,) bool mask the caller compacts its working state to, once
                finished pairs make up a quarter of the set (``running`` is then all True).
            finished: every pair is done; the loop stops.
        """
        if step == max_iters:
            done = running
        else:
            done = kkt <= tol if all_running else running & (kkt <= tol)
        if not bool(done.any()):
            return running, all_running, None, False
        self.retire(done, idx, f, gram, kkt, iterations, tol)
        running = running & ~done
        n_running = int(running.sum())
        if n_running == 0:
            return running, False, None, True
        if n_running > 0.75 * running.numel():
            return running, False, None, False
        return torch.ones(n_running, dtype=torch.bool, device=running.device), True, running, False


def iterate_compact(
    A: Tensor, p: Tensor, eps: Tensor, f_init: Tensor, max_iters: int, tol: float,
    accelerate: bool | str = False,
) -> tuple[Tensor, Tensor, Tensor, Tensor, Tensor]:
    """Forward iterations without autograd, computing only the pairs still running.

    Finished pairs are written out and dropped from the working set once they make up a
    quarter of it, so a batch costs about its mean iteration count, not its maximum.

    Args:
        A: (B, N, d) float64. p, eps: (B,) float64. f_init: (B, d) unit start.
        accelerate: False (plain MM), True or "anderson" (safeguarded Anderson, see the
            module docstring) or "newton" (safeguarded Newton tail, see
            :mod:`twoview.ops._ihls_newton`).

    Returns:
        f (B, d), Gamma(f) (B, d, d), iterations (B,), active (B,) (True where max_iters
        was hit), kkt (B,).
    """
    batch, _, dim = A.shape
    outputs = FinishedPairs(f_init, dim)
    idx = torch.arange(batch, device=A.device)
    A_w, At_w, f_w = A, A.transpose(1, 2).contiguous(), f_init.clone()
    weigh = _Weights(p, eps)
    weights = weigh(torch.bmm(f_w.unsqueeze(1), At_w), objective=False)[0]
    it_w = torch.zeros(batch, dtype=torch.int64, device=A.device)
    running = torch.ones(batch, dtype=torch.bool, device=A.device)  # within the working set
    all_running = True  # lets the common case skip the masking ops
    xs: list[Tensor] = []  # Anderson history: iterates and their MM images
    gs: list[Tensor] = []
    anderson = accelerate in (True, "anderson")
    newton = None
    if accelerate == "newton":
        from twoview.ops._ihls_newton import NewtonTail  # imports this module

        newton = NewtonTail(p, eps, batch, dim)
    for step in range(max_iters + 1):
        gram = torch.bmm(At_w * weights, A_w)
        kkt_w = relative_kkt(gram, f_w)
        running, all_running, keep, finished = outputs.advance(
            step, max_iters, tol, running, all_running, idx, f_w, gram, kkt_w, it_w)
        if finished:
            break
        if keep is not None:
            A_w, At_w, f_w = A_w[keep], At_w[keep], f_w[keep]
            gram, idx, it_w, kkt_w = gram[keep], idx[keep], it_w[keep], kkt_w[keep]
            weigh.compact(keep)
            xs, gs = [x[keep] for x in xs], [g[keep] for g in gs]
            if newton is not None:
                newton.compact(keep)
        f_mm = u_min(gram)[0]
        f_mm = torch.where((f_mm * f_w).sum(-1, keepdim=True) < 0, -f_mm, f_mm)
        if anderson:
            f_w, weights = _accelerated_step(f_w, f_mm, kkt_w, xs, gs, At_w, weigh)
        elif newton is not None:
            f_w, weights = newton.step(f_w, f_mm, gram, kkt_w, At_w, weigh, running)
        else:
            f_w = f_mm
            weights = weigh(torch.bmm(f_w.unsqueeze(1), At_w), objective=False)[0]
        # pairs that finished but are still in the working set keep iterating harmlessly:
        # their outputs were written when they finished
        it_w += 1 if all_running else running
    return outputs.result()


def _accelerated_step(
    f: Tensor, f_mm: Tensor, kkt: Tensor, xs: list[Tensor], gs: list[Tensor],
    At: Tensor, weigh: _Weights,
) -> tuple[Tensor, Tensor]:
    """One safeguarded Anderson step; updates the history in place.

    Returns the next iterate (B, d) and its weights (B, 1, N).
    """
    xs.append(f)
    gs.append(f_mm)
    if len(xs) > _AA_MEMORY + 1:
        del xs[0], gs[0]
    use = kkt <= _AA_START_KKT
    if len(xs) < 2 or not bool(use.any()):
        weights = weigh(torch.bmm(f_mm.unsqueeze(1), At), objective=False)[0]
        return f_mm, weights
    f_aa = _anderson(xs, gs)
    f_aa = torch.where((f_aa * f_mm).sum(-1, keepdim=True) < 0, -f_aa, f_aa)
    use = use & torch.isfinite(f_aa).all(-1)
    candidates = torch.stack((f_mm, torch.where(use[:, None], f_aa, f_mm)), 1)  # (B, 2, d)
    residual = torch.bmm(candidates, At)  # both candidates in one pass over A
    obj = weigh.objective(residual)
    take = use & (obj[:, 1] <= obj[:, 0])
    f_next = torch.where(take[:, None], candidates[:, 1], f_mm)
    return f_next, weigh.chosen_weights(torch.where(take[:, None, None], residual[:, 1:],
                                                     residual[:, :1]))
