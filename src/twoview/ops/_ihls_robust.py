"""The formulas of IHLS, each written once: robust weight, its slope, and the KKT residual.

With s = r^2 / eps the objective term is (1 + s)^(p/2) (eps^(p/2) times ((r^2 + eps)^(p/2)),
so the same minimiser). The majorise-minimise weight is

    w(r) = (1 + s)^((p-2)/2),

dividing by eps^((p-2)/2) keeps Gamma = A^T diag(w) A well scaled. The Hessian of the
objective uses phi'(r) with phi(r) = w(r) r:

    phi'(r) = (1 + s)^((p-4)/2) (1 + (p-1) s) = w(r) (1 + (p-1) s) / (1 + s).

The KKT (stationarity) residual on the unit sphere is the tangent part of Gamma f.
"""

from __future__ import annotations

import torch
from torch import Tensor

_TINY = torch.finfo(torch.float64).tiny
# exponents with a square-root form of (1 + s)^((p-2)/2), equal to rounding
_SQRT_FORMS = (0.5, 1.0, 2.0)


def scaled_weight(s: Tensor, p: Tensor, p_value: float | None = None,
                  inplace: bool = False) -> Tensor:
    """(1 + s)^((p-2)/2) for s = r^2 / eps: the one definition of the IRLS weight.

    Args:
        s: scaled squared residuals, any shape.
        p: exponent, broadcastable to ``s``.
        p_value: p as a float when it is the same for every element; 0.5, 1 and 2 then
            use square roots instead of log1p/exp (same value to rounding, cheaper).
        inplace: overwrite ``s`` (no autograd through it).

    Returns:
        weights in (0, 1], shape of ``s``.
    """
    if p_value == 2.0:
        return s.fill_(1.0) if inplace else torch.ones_like(s)
    if p_value in _SQRT_FORMS:
        q = s.add_(1.0).sqrt_() if inplace else (s + 1.0).sqrt()  # (1 + s)^(1/2)
        if p_value == 1.0:
            return q.reciprocal_() if inplace else q.reciprocal()
        # p = 0.5: ((1 + s)^(1/2) (1 + s)^(1/4))^-1 (reciprocal of sqrt: faster than rsqrt)
        return q.mul_(q.sqrt()).reciprocal_() if inplace else (q * q.sqrt()).reciprocal()
    log1p = s.log1p_() if inplace else s.log1p()
    exponent = (p - 2.0) * 0.5
    return log1p.mul_(exponent).exp_() if inplace else (log1p * exponent).exp()


def robust_weights(residual: Tensor, p: Tensor, eps: Tensor) -> Tensor:
    """IRLS weights ((r^2 + eps) / eps)^((p-2)/2), scaled into (0, 1].

    Args:
        residual: (B, N) residuals r = A f.
        p, eps: (B,) parameters.

    Returns:
        (B, N) weights (differentiable in all inputs).
    """
    return scaled_weight(residual.square() / eps[:, None], p[:, None])


def weight_and_slope(residual: Tensor, p: Tensor, eps: Tensor) -> tuple[Tensor, Tensor]:
    """w(r) and phi'(r) of phi(r) = w(r) r (the Hessian's row weights), each (B, N).

    Args:
        residual: (B, N). p, eps: (B,).
    """
    s = residual.square() / eps[:, None]
    w = scaled_weight(s, p[:, None])
    return w, w * (1.0 + (p[:, None] - 1.0) * s) / (1.0 + s)


def constant_value(p: Tensor) -> float | None:
    """p as a float when all of the (B,) entries are equal, else None."""
    if not p.numel():
        return None
    first = float(p[0].detach())
    return first if bool((p.detach() == first).all()) else None


class RobustWeight:
    """The weight of a working set of pairs: scaled residuals t = r / sqrt(eps), (B, 1, N)
    (the row sets of :mod:`twoview.ops._ihls_rows` give them) -> weights (B, 1, N).

    Args:
        p: (B,) float64 exponents.
    """

    def __init__(self, p: Tensor) -> None:
        self.p_value = constant_value(p)
        self.p = p[:, None, None]

    def subset(self, keep: Tensor) -> RobustWeight:
        """The weight of the pairs selected by ``keep`` (index or mask), a new object."""
        new = object.__new__(RobustWeight)
        new.p_value, new.p = self.p_value, self.p[keep]
        return new

    def __call__(self, scaled_residual: Tensor) -> Tensor:
        """Weights of t = r / sqrt(eps); overwrites t unless autograd is recording (then
        the log1p/exp form, which carries the gradient in p)."""
        if torch.is_grad_enabled():
            return scaled_weight(scaled_residual.square(), self.p)
        return scaled_weight(scaled_residual.square_(), self.p, self.p_value, inplace=True)


def project_tangent(v: Tensor, f: Tensor) -> Tensor:
    """(I - f f^T) v for unit f, both (B, d): the part of v tangent to the sphere at f."""
    return v - (v * f).sum(-1, keepdim=True) * f


def relative_kkt(gram: Tensor, f: Tensor) -> Tensor:
    """The relative KKT residual ||(I - f f^T) Gamma f|| / trace(Gamma), shape (B,).

    Args:
        gram: (B, d, d) Gamma. f: (B, d) unit vectors.
    """
    tangent = project_tangent(torch.bmm(gram, f[..., None])[..., 0], f)
    trace = torch.diagonal(gram, dim1=-2, dim2=-1).sum(-1)
    return tangent.norm(dim=-1) / trace.clamp_min(_TINY)
