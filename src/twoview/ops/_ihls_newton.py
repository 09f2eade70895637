"""Safeguarded Riemannian Newton tail of IHLS (``accelerate="newton"``, see
:mod:`twoview.ops.ihls`).

Objective, scaled as in :class:`twoview.ops._ihls_forward._Weights`:
J(f) = sum_n (1 + s_n)^(p/2), s = r^2 / eps, r = A f, ||f|| = 1. Its Euclidean gradient is
(p / eps) Gamma f with the IRLS Gram Gamma = A^T diag(w) A, w = (1 + s)^((p-2)/2), and its
Euclidean Hessian is (p / eps) H, H = A^T diag(h) A, h = (1 + s)^((p-4)/2) (1 + (p-1) s).
On the sphere the Riemannian gradient is P Gamma f and the Riemannian Hessian is
P (H - lambda I) P (both times p / eps), P = I - f f^T, lambda = f^T Gamma f. A Newton step
solves P (H - lambda I) P eta = -P Gamma f on the tangent space; f + eta is normalised.

When a pair may take a Newton step. Along most of the majorise-minimise (MM) path the
Riemannian Hessian is indefinite: with p < 1 every residual beyond sqrt(eps / (1 - p)) adds
negative curvature, and on the synthetic benchmark (p = 0.5, eps = 1e-6) most inlier
residuals are. The MM iterates then wander between nearby local minima for tens of steps,
and any step that leaves the MM path there (a Newton step at a point where the Hessian
happens to be positive definite, or an Anderson extrapolation) often ends at another
minimum than plain IHLS. So a pair stays on the plain MM path until its MM iteration is in
the linear regime of a minimum: its relative KKT residual is at most ``START_KKT`` and the
last ``STEADY_STEPS`` MM steps point the same way (cosine >= ``COS_MIN``) and shrink at a
steady rate. Only then is H formed (for that pair only) and a Newton step tried.

Safeguard. The Newton candidate is taken when the tangent Hessian is positive definite
(Cholesky), the step is no longer than ``TRUST`` times the distance to the limit that the
MM rate predicts (or than the previous Newton step, within a chain of Newton steps), and
its objective is no larger than that of the plain MM step f_mm; both objectives come from
one residual pass. MM guarantees J(f_mm) <= J(f), so the objective never increases. A pair
whose Newton step is refused continues with MM steps, the detector starts over, and the
pair waits 1, 2, 4, ... steps before its next try. Iterations, the convergence test and
the outputs are those of :func:`twoview.ops._ihls_forward.iterate_compact`.

Measured (synthetic_easy, 64 pairs, N = 2048, tol 1e-8, max_iters 100): mean 45.5
iterations against 70.9 for plain IHLS (whose 30% of pairs hit max_iters) and 39.9 for
Anderson, with no pair at another minimum than plain IHLS (Anderson: 6). The gain is
bounded by how late the MM path enters the final basin, not by the tail: at tol 1e-13 on
the test problems it needs 3-5x fewer iterations than plain IHLS.
"""

from __future__ import annotations

import torch
from torch import Tensor

from twoview.ops._ihls_forward import _TINY, _Weights

# relative KKT residual below which the detector may let a pair take Newton steps
START_KKT = 1e-4
# the MM linear regime: this many consecutive MM steps with cosine >= COS_MIN between
# successive steps, a step-length ratio below 1 that changes by at most RATE_TOL (with 2
# instead of 3, 3 of about 230 test pairs ended at another minimum than plain IHLS)
STEADY_STEPS = 3
COS_MIN = 0.99
RATE_TOL = 0.1
# a first Newton step may be this many times the distance to the MM limit that the MM
# rate predicts, ||f_mm - f|| / (1 - rate)
TRUST = 4.0
# after a refused Newton step a pair waits 1, 2, 4, ... up to MAX_BACKOFF steps before the
# next try (near flat minima the Hessian can stay indefinite for tens of steps)
MAX_BACKOFF = 16
# The Newton branch costs about 1 ms of small tensor ops per step on a CPU core, almost
# whatever the number of pairs in it, while one more MM step costs a pair about 1/64 of a
# full-batch step (~0.05 ms at N = 2048), so eligible pairs wait (taking MM steps) until
# they make up 1/GROUP of the working set or one of them has waited MAX_WAIT steps.
GROUP = 8
MAX_WAIT = 2


def hessian_weights(residual: Tensor, p: Tensor, eps: Tensor) -> Tensor:
    """Scaled Hessian weights h = (1 + s)^((p-4)/2) (1 + (p-1) s), s = r^2 / eps.

    Args:
        residual: (B, 1, N) residuals r = A f, overwritten. p, eps: (B,).

    Returns:
        (B, 1, N); h < 0 where s > 1 / (1 - p), the concave part of the loss.
    """
    s = residual.square_().div_(eps[:, None, None])
    if bool((p == 0.5).all()):  # (1 - s / 2) / (1 + s)^(7/4) with square roots only
        u = s + 1.0
        q = u.sqrt()
        return s.mul_(-0.5).add_(1.0).div_(u.mul_(q).mul_(q.sqrt_()))
    p = p[:, None, None]
    return torch.exp(torch.log1p(s) * ((p - 4.0) * 0.5)).mul_(s.mul_(p - 1.0).add_(1.0))


def newton_candidate(gram: Tensor, hess: Tensor, f: Tensor) -> tuple[Tensor, Tensor, Tensor]:
    """One Riemannian Newton step on the unit sphere.

    The tangent Hessian P (H - lambda I) P is made invertible by adding alpha f f^T
    (alpha = trace(Gamma) / d, the scale of Gamma); f is then an eigenvector with
    eigenvalue alpha, so the matrix is positive definite exactly when the tangent Hessian
    is, and the solution of M eta = -P Gamma f is tangent.

    Args:
        gram: (S, d, d) Gamma(f). hess: (S, d, d) H(f). f: (S, d) unit vectors.

    Returns:
        f_new (S, d) unit, ok (S,) (positive definite and finite), ||eta|| (S,).
    """
    dim = f.shape[-1]
    col = f[:, :, None]
    ff = torch.bmm(col, col.mT)
    eye = torch.eye(dim, dtype=f.dtype, device=f.device)
    gf = torch.bmm(gram, col)
    lam = torch.bmm(col.mT, gf)  # (S, 1, 1)
    proj = eye - ff
    alpha = torch.diagonal(gram, dim1=-2, dim2=-1).sum(-1)[:, None, None] / dim
    mat = torch.baddbmm(alpha * ff, torch.bmm(proj, hess - lam * eye), proj)
    chol, info = torch.linalg.cholesky_ex(mat)
    eta = torch.cholesky_solve(lam * col - gf, chol)[..., 0]  # -P Gamma f = lam f - Gamma f
    step = eta.norm(dim=-1)
    f_new = f + eta
    f_new = f_new / f_new.norm(dim=-1, keepdim=True)
    ok = (info == 0) & torch.isfinite(step)
    return f_new, ok, step


class NewtonTail:
    """Per-pair detector state and the safeguarded Newton step of the compacting loop.

    Args:
        p, eps: (B,) parameters. batch, dim: B and d.
    """

    def __init__(self, p: Tensor, eps: Tensor, batch: int, dim: int) -> None:
        def zeros(dtype: torch.dtype) -> Tensor:
            return torch.zeros(batch, dtype=dtype, device=p.device)

        self.p, self.eps = p, eps
        self.d_prev = p.new_zeros(batch, dim)  # last MM step, zero after a Newton step
        self.rate_prev = p.new_zeros(batch)
        self.step_prev = p.new_zeros(batch)  # ||eta|| of the last Newton step
        self.chain = zeros(torch.bool)  # the last step was a Newton step
        # steady MM steps in a row; steps to wait after a refusal, and the next such wait;
        # steps waited for the group to fill
        self.steady, self.cooldown, self.waited = (zeros(torch.int64) for _ in range(3))
        self.backoff = torch.ones(batch, dtype=torch.int64, device=p.device)

    def compact(self, keep: Tensor) -> None:
        for name in ("p", "eps", "d_prev", "rate_prev", "step_prev", "chain", "steady",
                     "cooldown", "waited", "backoff"):
            setattr(self, name, getattr(self, name)[keep])

    def _eligible(self, f: Tensor, f_mm: Tensor, kkt: Tensor, running: Tensor
                  ) -> tuple[Tensor, Tensor]:
        """(W,) bool: pairs that may try a Newton step now; (W,) bound on the step length."""
        d = f_mm - f
        length = d.norm(dim=-1)
        prev = self.d_prev.norm(dim=-1)
        cosine = (d * self.d_prev).sum(-1) / (length * prev).clamp_min(_TINY)
        rate = length / prev.clamp_min(_TINY)
        steady = (cosine >= COS_MIN) & (rate < 1.0) & ((rate - self.rate_prev).abs() <= RATE_TOL)
        self.steady = torch.where(steady, self.steady + 1, 0)
        self.d_prev, self.rate_prev = d, rate
        self.cooldown = (self.cooldown - 1).clamp_min_(0)
        eligible = ((kkt <= START_KKT) & ((self.steady >= STEADY_STEPS) | self.chain)
                    & (self.cooldown == 0) & running)
        bound = torch.where(self.chain, self.step_prev,
                            TRUST * length / (1.0 - rate).clamp_min(_TINY))
        return eligible, bound

    def step(self, f: Tensor, f_mm: Tensor, gram: Tensor, kkt: Tensor, At: Tensor,
             weigh: _Weights, running: Tensor) -> tuple[Tensor, Tensor]:
        """The next iterate of the working set and its IRLS weights.

        Args:
            f: (W, d) iterates; f_mm: (W, d) their MM steps u_min(Gamma(f)), sign-aligned
            with f; gram: (W, d, d) Gamma(f); kkt: (W,) relative KKT residuals;
            At: (W, d, N), the transposed design matrices; running: (W,) bool, False
            for pairs that already finished but are still in the working set.

        Returns:
            f_next (W, d), weights at f_next (W, 1, N).
        """
        eligible, bound = self._eligible(f, f_mm, kkt, running)
        residual = torch.bmm(f_mm.unsqueeze(1), At)
        n_eligible = int(eligible.sum())
        if n_eligible == 0 or (n_eligible * GROUP < eligible.numel()
                               and not bool((self.waited[eligible] >= MAX_WAIT).any())):
            self.waited = torch.where(eligible, self.waited + 1, 0)
            self.chain &= eligible  # a waiting pair stays in its chain of Newton steps
            return f_mm, weigh(residual, objective=False)[0]
        sel = eligible.nonzero()[:, 0]
        At_s, f_s = At[sel], f[sel]
        h = hessian_weights(torch.bmm(f_s.unsqueeze(1), At_s), self.p[sel], self.eps[sel])
        hess = torch.bmm(At_s * h, At_s.mT)  # saves gathering A[sel]
        f_nt, ok, length = newton_candidate(gram[sel], hess, f_s)
        ok &= length <= bound[sel]
        weights_next, obj_mm = weigh(residual, objective=True)
        sub = weigh.select(sel)
        state = torch.bmm(f_nt.unsqueeze(1), At_s)
        obj_nt = sub.objective(state)  # overwrites state with what chosen_weights needs
        take = ok & (obj_nt[:, 0] <= obj_mm[sel, 0])  # also False for a NaN objective
        taken, refused = sel[take], sel[~take]
        f_next = f_mm.clone()
        f_next[taken] = f_nt[take]
        weights_next[taken] = sub.chosen_weights(state)[take]
        self.waited = torch.zeros_like(self.waited)
        self.chain = torch.zeros_like(self.chain)
        self.chain[taken] = True
        self.step_prev[taken] = length[take]
        self.d_prev[taken] = 0.0  # the next MM step is not comparable with this one
        self.backoff[taken] = 1
        self.cooldown[refused] = self.backoff[refused]
        self.backoff[refused] = (2 * self.backoff[refused]).clamp_max_(MAX_BACKOFF)
        return f_next, weights_next
