"""The IHLS solver as a module, with optionally learned robustness parameters p and eps."""

from __future__ import annotations

import math

import torch
from torch import Tensor, nn

from twoview.errors import UsageError
from twoview.ops import Backward, EpipolarRows, IHLSResult, ihls_solve

__all__ = ["IHLSSolver"]


class IHLSSolver(nn.Module):
    """Module wrapper of :func:`twoview.ops.ihls_solve`.

    Minimises sum_n ((A f)_n^2 + eps)^(p/2) over ||f|| = 1 with an implicit (or unrolled)
    backward. With ``learn_p`` the exponent is p = 2 sigmoid(p_logit), so it stays in (0, 2);
    with ``learn_eps`` eps = exp(log_eps). Both start at the given values. Fixed values are
    non-persistent float64 buffers (they follow ``.to(device)`` but are not in the state dict).

    Args:
        p: exponent of the robust loss, in (0, 2] (in (0, 2) when learned).
        eps: smoothing > 0.
        max_iters: maximum number of reweighting steps.
        tol: convergence threshold on the relative KKT residual (1e-6, the default job's;
            the paper's rows set 1e-8, the default of :func:`twoview.ops.ihls_solve`).
        backward: "implicit" (implicit function theorem) or "unrolled" (BPTT ablation).
        unroll_depth: with ``backward="unrolled"`` only: None backpropagates through every
            iteration; K >= 1 through K reweighting steps from the detached solution
            (truncated backpropagation, see :func:`twoview.ops.ihls_solve`).
        learn_p: make p a learned parameter (via its logit).
        learn_eps: make eps a learned parameter (via its log).
        warm_start: tells :class:`~twoview.models.GeometryHead` to start each solve from the
            previous estimate instead of the gamma-weighted least-squares solution (the
            official code's choice). The solver itself always uses the ``f0`` it is given.
    """

    def __init__(
        self,
        p: float = 0.5,
        eps: float = 1e-6,
        max_iters: int = 100,
        tol: float = 1e-6,
        backward: str = "implicit",
        unroll_depth: int | None = None,
        learn_p: bool = False,
        learn_eps: bool = False,
        warm_start: bool = False,
    ) -> None:
        super().__init__()
        p, eps = float(p), float(eps)
        if not 0.0 < p <= 2.0 or (learn_p and p == 2.0):
            raise UsageError(f"p: must lie in (0, 2] ((0, 2) when learned), got {p}")
        if not eps > 0.0:
            raise UsageError(f"eps: must be > 0, got {eps}")
        if max_iters < 0:
            raise UsageError(f"max_iters: must be >= 0, got {max_iters}")
        if tol < 0:
            raise UsageError(f"tol: must be >= 0, got {tol}")
        if backward not in tuple(Backward):
            raise UsageError(f"backward: must be 'implicit' or 'unrolled', got {backward!r}")
        if unroll_depth is not None:
            if isinstance(unroll_depth, bool) or not isinstance(unroll_depth, int) \
                    or unroll_depth < 1:
                raise UsageError(f"unroll_depth: must be a positive integer or null, got "
                                 f"{unroll_depth!r}")
            if backward != Backward.UNROLLED.value:
                raise UsageError(f"unroll_depth: needs backward='unrolled', got {backward!r}")
        self.max_iters = int(max_iters)
        self.tol = float(tol)
        self.backward = Backward(backward).value
        self.unroll_depth = None if unroll_depth is None else int(unroll_depth)
        self.learn_p = bool(learn_p)
        self.learn_eps = bool(learn_eps)
        self.warm_start = bool(warm_start)
        if self.learn_p:
            q = p / 2.0
            self.p_logit = nn.Parameter(torch.tensor(math.log(q / (1.0 - q))))
        else:
            self.register_buffer("_p_fixed", torch.tensor(p, dtype=torch.float64), persistent=False)
        if self.learn_eps:
            self.log_eps = nn.Parameter(torch.tensor(math.log(eps)))
        else:
            self.register_buffer(
                "_eps_fixed", torch.tensor(eps, dtype=torch.float64), persistent=False
            )

    @property
    def p(self) -> Tensor:
        """Current exponent, a () tensor (differentiable when learned)."""
        if self.learn_p:
            return 2.0 * torch.sigmoid(self.p_logit)
        return self._p_fixed

    @property
    def eps(self) -> Tensor:
        """Current smoothing, a () tensor (differentiable when learned)."""
        if self.learn_eps:
            return torch.exp(self.log_eps)
        return self._eps_fixed

    def forward(self, A: Tensor | EpipolarRows, f0: Tensor | None = None) -> IHLSResult:
        """Solve the robust homogeneous least-squares problems.

        Args:
            A: (B, N, d) design matrix with rows already scaled by the weights gamma; all-zero
                rows are padding. Or :class:`~twoview.ops.EpipolarRows` (x0, x1 (B, N, 2),
                gamma (B, N)), whose Gamma the solver builds from Kronecker factor tables.
            f0: optional (B, d) starting point (not differentiated); gamma-weighted least
                squares when None.

        Returns:
            :class:`~twoview.ops.IHLSResult` with f (B, d) unit norm in the dtype of ``A``,
            iterations (B,), converged (B,), kkt_residual (B,), degenerate (B,).
        """
        if not isinstance(A, EpipolarRows) and (not isinstance(A, Tensor) or A.ndim != 3):
            shape = tuple(A.shape) if isinstance(A, Tensor) else type(A).__name__
            raise ValueError(f"A: expected shape (B, N, d), got {shape}")
        if f0 is not None:
            f0 = f0.detach()
        return ihls_solve(
            A, self.p, self.eps, f0,
            max_iters=self.max_iters, tol=self.tol, backward=self.backward,
            unroll_depth=self.unroll_depth,
        )  # fmt: skip

    def extra_repr(self) -> str:
        return (
            f"p={float(self.p.detach()):.4g}, eps={float(self.eps.detach()):.3g}, "
            f"max_iters={self.max_iters}, "
            f"tol={self.tol:g}, backward={self.backward!r}, unroll_depth={self.unroll_depth}, "
            f"learn_p={self.learn_p}, "
            f"learn_eps={self.learn_eps}, warm_start={self.warm_start}"
        )
