"""The learned geometry head of IHLS: g_init + weighted 8-point, then M x (g_ref + IHLS).

All geometry runs in float64 in a per-pair working frame c = T x (homogeneous):

* ``mode="fundamental"``: T is the Hartley normalisation over the valid matches of each view,
  the frame matrix is the normalised fundamental matrix F_c, and F = T1^T F_c T0;
* ``mode="essential"``: T = K^-1 (K-normalised coordinates), the frame matrix is the
  essential matrix E, and F = K1^-T E K0^-1.

The estimates F_m are returned in pixel coordinates with unit Frobenius norm and the entry of
largest magnitude positive (the convention of :func:`twoview.geometry.weighted_eight_point`).
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any, Literal

import torch
from torch import Tensor, nn

from twoview.geometry import (
    normalize_points,
    project_rank2,
    symmetric_epipolar_distance,
    weighted_eight_point,
)
from twoview.models.solver import IHLSSolver
from twoview.models.tau_schema import check_tau_schema, resolve_tau_schema
from twoview.models.weightnet import WeightNet
from twoview.ops import EpipolarRows

__all__ = [
    "GeometryHead", "INIT_CHANNELS", "REF_CHANNELS", "check_matches", "hartley_features",
    "match_features",
]

INIT_CHANNELS = 8
"""Input channels of g_init: frame coordinates (x0, y0, x1, y1) and tau (4)."""

REF_CHANNELS = 10
"""Input channels of g_ref: those of g_init, the scaled residual and the previous weight."""

Mode = Literal["fundamental", "essential"]


def _unit_frobenius(M: Tensor) -> Tensor:
    """(B, 3, 3) scaled to unit Frobenius norm with the largest-|.| entry positive."""
    flat = M.flatten(-2)
    flat = flat / (flat * flat).sum(-1, keepdim=True).clamp_min(1e-300).sqrt()
    idx = flat.detach().abs().argmax(-1, keepdim=True)
    sign = torch.where(flat.detach().gather(-1, idx) < 0, -1.0, 1.0).to(flat.dtype)
    return (flat * sign).unflatten(-1, (3, 3))


def _apply_h(T: Tensor, x: Tensor) -> Tensor:
    """Apply an affine (B, 3, 3) transform (last row 0 0 1) to (B, N, 2) points."""
    return x @ T[:, :2, :2].mT + T[:, None, :2, 2]


def check_matches(x0: Tensor, x1: Tensor, tau: Tensor, mask: Tensor, min_n: int = 8) -> None:
    """Guard the match inputs of the head contract.

    Args:
        x0: (B, N, 2) with N >= ``min_n``.
        x1: (B, N, 2).
        tau: (B, N, 4).
        mask: (B, N).

    Raises:
        ValueError: a non-tensor or a wrong shape, naming the input.
    """
    for name, t in (("x0", x0), ("x1", x1), ("tau", tau), ("mask", mask)):
        if not isinstance(t, Tensor):
            raise ValueError(f"{name}: expected a tensor, got {type(t).__name__}")
    if x0.ndim != 3 or x0.shape[-1] != 2 or x0.shape[1] < min_n:
        raise ValueError(f"x0: expected shape (B, N>={min_n}, 2), got {tuple(x0.shape)}")
    b, n = x0.shape[:2]
    expected = {"x1": (x1, (b, n, 2)), "tau": (tau, (b, n, 4)), "mask": (mask, (b, n))}
    for name, (t, shape) in expected.items():
        if tuple(t.shape) != shape:
            raise ValueError(f"{name}: expected shape {shape}, got {tuple(t.shape)}")


def match_features(c0: Tensor, c1: Tensor, tau: Tensor, mask: Tensor, use_tau: bool) -> Tensor:
    """The g_init input [c0, c1, tau] of each match, float64, exactly 0 at padding.

    Args:
        c0, c1: (B, N, 2) working-frame coordinates.
        tau: (B, N, 4) side features; all zeros when not ``use_tau`` (the "no side
            features" ablation keeps the channels).
        mask: (B, N) bool (or 0/1), True at valid matches.
        use_tau: feed tau.

    Returns:
        (B, N, INIT_CHANNELS) features.
    """
    f64 = torch.float64
    m = (mask != 0)[..., None]
    zero = torch.zeros((), dtype=f64, device=c0.device)
    tau_f = torch.where(m, tau.to(f64), zero) if use_tau else torch.zeros_like(tau, dtype=f64)
    return torch.where(m, torch.cat([c0.to(f64), c1.to(f64), tau_f], dim=-1), zero)


def hartley_features(x0: Tensor, x1: Tensor, tau: Tensor, mask: Tensor, use_tau: bool) -> Tensor:
    """:func:`match_features` of the pixel matches Hartley-normalised over the valid ones.

    Args:
        x0, x1: (B, N, 2) pixel matches (values at padding are ignored).
        tau: (B, N, 4) side features.
        mask: (B, N) bool (or 0/1), True at valid matches.
        use_tau: feed tau (zeros otherwise).

    Returns:
        (B, N, INIT_CHANNELS) float64 features, 0 at padding.
    """
    f64 = torch.float64
    m = mask != 0
    zero = torch.zeros((), dtype=f64, device=x0.device)
    c0, _ = normalize_points(torch.where(m[..., None], x0.to(f64), zero), m.to(f64))
    c1, _ = normalize_points(torch.where(m[..., None], x1.to(f64), zero), m.to(f64))
    return match_features(c0, c1, tau, m, use_tau)


class GeometryHead(nn.Module):
    """Learned outlier-robust two-view geometry: F_0 from g_init, then M IHLS refinements.

    Step 0: gamma_0 = g_init(c0, c1, tau) and F_0 = weighted 8-point with gamma_0.
    Step m = 1..M: r = symmetric epipolar distance of the matches under F_{m-1} (pixels),
    gamma_m = g_ref(c0, c1, tau, min(r, clamp) / clamp, gamma_{m-1}) (shared weights across
    steps), A = the epipolar rows gamma_m kron(c1h, c0h) (zero at padding; the solver gets
    them as ``EpipolarRows``), f = IHLS(A) started from the gamma-weighted least-squares
    solution (or from F_{m-1} if ``solver.warm_start``),
    F_m = de-normalise(project_rank2(f)). Gradients flow into both nets through the IHLS
    backward, the 8-point solve and the residual input of g_ref.

    Args:
        g_init: weight net with ``in_channels == INIT_CHANNELS`` (8).
        g_ref: weight net with ``in_channels == REF_CHANNELS`` (10).
        solver: the IHLS solver of the refinement steps.
        iterations: number M >= 0 of refinement steps.
        mode: "fundamental" (uncalibrated, Hartley frame) or "essential" (K-normalised frame;
            K0, K1 required in ``forward``).
        residual_clamp: clamp (pixels) of the symmetric epipolar distance fed to g_ref, which
            sees it rescaled to [0, 1].
        use_tau: feed the side features tau; when False they are replaced by zeros (the
            "no side features" ablation; channel counts stay the same).
        eval_iterations: number of refinement steps in eval mode (validation, test, the
            learned estimator); None uses ``iterations``. g_ref is shared across steps, so
            running more steps at test time than in training is the same model, unrolled
            further.
        init: optional start module (:class:`~twoview.models.GuidedHypothesisInit`: F_0
            from a gamma_0-guided hypothesize-and-verify search and a weighted 8-point fit
            on its consensus set) instead of the weighted 8-point fit on all matches (None,
            the paper's start).
        tau_schema: the 4 channel names of the tau this head reads (see
            :mod:`twoview.models.tau_schema`); None: the synthetic schema (also what a
            checkpoint without it gets). ``forward`` refuses tau of another stated schema.
    """

    def __init__(
        self,
        g_init: WeightNet,
        g_ref: WeightNet,
        solver: IHLSSolver,
        iterations: int = 2,
        mode: Mode = "fundamental",
        residual_clamp: float = 25.0,
        use_tau: bool = True,
        eval_iterations: int | None = None,
        init: nn.Module | None = None,
        tau_schema: Sequence[str] | None = None,
    ) -> None:
        super().__init__()
        if getattr(g_init, "in_channels", INIT_CHANNELS) != INIT_CHANNELS:
            raise ValueError(
                f"g_init: expected in_channels={INIT_CHANNELS}, got {g_init.in_channels}"
            )
        if getattr(g_ref, "in_channels", REF_CHANNELS) != REF_CHANNELS:
            raise ValueError(f"g_ref: expected in_channels={REF_CHANNELS}, got {g_ref.in_channels}")
        if iterations < 0:
            raise ValueError(f"iterations: must be >= 0, got {iterations}")
        if eval_iterations is not None and eval_iterations < 0:
            raise ValueError(f"eval_iterations: must be >= 0 or None, got {eval_iterations}")
        if mode not in ("fundamental", "essential"):
            raise ValueError(f"mode: must be 'fundamental' or 'essential', got {mode!r}")
        if not residual_clamp > 0:
            raise ValueError(f"residual_clamp: must be > 0, got {residual_clamp}")
        self.g_init = g_init
        self.g_ref = g_ref
        self.solver = solver
        self.iterations = int(iterations)
        self.mode = mode
        self.residual_clamp = float(residual_clamp)
        self.use_tau = bool(use_tau)
        self.eval_iterations = None if eval_iterations is None else int(eval_iterations)
        self.init = init
        self.tau_schema = resolve_tau_schema(tau_schema)

    @property
    def num_steps(self) -> int:
        """Refinement steps M of the current mode (``eval_iterations`` in eval mode)."""
        if not self.training and self.eval_iterations is not None:
            return self.eval_iterations
        return self.iterations

    # ------------------------------------------------------------------ helpers
    def _check(
        self,
        x0: Tensor,
        x1: Tensor,
        tau: Tensor,
        mask: Tensor,
        K0: Tensor | None,
        K1: Tensor | None,
    ) -> None:
        check_matches(x0, x1, tau, mask)
        b = x0.shape[0]
        if self.mode == "essential":
            for name, K in (("K0", K0), ("K1", K1)):
                if K is None:
                    raise ValueError(f"{name}: required in essential mode")
                if tuple(K.shape) != (b, 3, 3):
                    raise ValueError(f"{name}: expected shape ({b}, 3, 3), got {tuple(K.shape)}")

    def _frame(
        self, x0: Tensor, x1: Tensor, w: Tensor, K0: Tensor | None, K1: Tensor | None
    ) -> tuple[Tensor, Tensor, Tensor, Tensor]:
        """Working-frame points c0, c1 (B, N, 2) and transforms T0, T1 (B, 3, 3), float64."""
        if self.mode == "essential":
            assert K0 is not None and K1 is not None
            T0 = torch.linalg.inv(K0.to(torch.float64))
            T1 = torch.linalg.inv(K1.to(torch.float64))
            return _apply_h(T0, x0), _apply_h(T1, x1), T0, T1
        c0, T0 = normalize_points(x0, w)
        c1, T1 = normalize_points(x1, w)
        return c0, c1, T0, T1

    def _to_pixels(self, Fc: Tensor, T0: Tensor, T1: Tensor) -> Tensor:
        return _unit_frobenius(T1.mT @ Fc @ T0)

    # ------------------------------------------------------------------ forward
    def forward(
        self,
        x0: Tensor,
        x1: Tensor,
        tau: Tensor,
        mask: Tensor,
        K0: Tensor | None = None,
        K1: Tensor | None = None,
        *,
        tau_schema: Any = None,
        start: nn.Module | Tensor | None = None,
        solve_last: bool = True,
        steps: int | None = None,
        gamma0: Tensor | None = None,
    ) -> dict[str, Any]:
        """Estimate the two-view geometry of a padded batch of matches.

        Args:
            x0: (B, N, 2) pixel coordinates in view 0, N >= 8.
            x1: (B, N, 2) matching pixel coordinates in view 1.
            tau: (B, N, 4) side features of the matches.
            mask: (B, N) bool, True at valid (non-padded) matches.
            K0: (B, 3, 3) intrinsics of view 0; required when ``mode == "essential"``.
            K1: (B, 3, 3) intrinsics of view 1; required when ``mode == "essential"``.
            tau_schema: the channel names of ``tau`` (one tuple, or a list with one per
                pair); None: not stated, not checked.
            start: a start module that replaces the head's own ``init`` for this call (same
                call contract, e.g. :class:`twoview.models.PoseLibStart` at test time), or
                a given (B, 3, 3) F_0 in pixels (e.g. a polished pose's, to re-weight the
                matches from its residuals); None: the head's ``init``.
            solve_last: False skips the last IHLS solve: step M then only computes
                gamma_M, so ``"F"`` (and ``"E"``) hold F_0 .. F_{M-1} (M entries; F_0 alone
                when M = 0) and the per-solve outputs have M - 1 columns. For callers that
                need the final weights but not F_M (the learned estimator's
                ``polish_from="start"``).
            steps: the refinement steps M of this call (>= 0); None: :attr:`num_steps`.
            gamma0: (B, N) weights gamma_0 that replace g_init's, e.g. ``"weights"[0]`` of
                an earlier call on the same matches (g_init is then not run); None: g_init.

        Returns:
            dict with
            ``"F"``: list of M+1 (M = :attr:`num_steps`) (B, 3, 3) fundamental matrices in
            pixels, x1^T F x0 = 0, unit Frobenius norm, dtype of ``x0``;
            ``"E"``: list of M+1 (B, 3, 3) unit-Frobenius essential matrices (rank 2, not
            projected to equal singular values) in essential mode, else None;
            ``"weights"``: list of M+1 (B, N) weights gamma_m in (0, 1), 0 at padding;
            ``"iterations"``: (B, M) int64 IHLS steps per refinement;
            ``"kkt_residual"``: (B, M) float64 relative KKT residual of each solve;
            ``"degenerate"``: (B, M) bool, solves flagged degenerate;
            ``"converged"``: (B,) bool, every solve converged and none was degenerate (True
            when M = 0).

        Raises:
            ValueError: malformed inputs, or a stated ``tau_schema`` that is not the head's.
        """
        self._check(x0, x1, tau, mask, K0, K1)
        check_tau_schema(self.tau_schema, tau_schema, self.use_tau)
        f64 = torch.float64
        m = mask != 0
        w = m.to(f64)
        zero = torch.zeros((), dtype=f64, device=x0.device)
        # Padded entries never reach the geometry (even non-finite ones).
        x0d = torch.where(m[..., None], x0.to(f64), zero)
        x1d = torch.where(m[..., None], x1.to(f64), zero)
        c0, c1, T0, T1 = self._frame(x0d, x1d, w, K0, K1)
        c0 = torch.where(m[..., None], c0, zero)
        c1 = torch.where(m[..., None], c1, zero)
        base = match_features(c0, c1, tau, m, self.use_tau)  # (B, N, 8)

        if gamma0 is None:
            gamma = self.g_init(base, m).to(f64) * w
        elif gamma0.shape != m.shape:
            raise ValueError(f"gamma0: must be (B, N) = {tuple(m.shape)}; "
                             f"got {tuple(gamma0.shape)}")
        else:
            gamma = gamma0.to(x0.device, f64) * w
        init = self.init if start is None else start
        if isinstance(init, Tensor):
            if init.shape != (x0.shape[0], 3, 3):
                raise ValueError(f"start: a given F_0 must be (B, 3, 3) = ({x0.shape[0]}, 3, 3);"
                                 f" got {tuple(init.shape)}")
            Fc = _unit_frobenius(torch.linalg.inv(T1).mT @ init.to(f64) @ torch.linalg.inv(T0))
        elif init is None:
            Fc = weighted_eight_point(c0, c1, gamma)
        else:
            Fc, _ = init(c0, c1, T0, T1, x0d, x1d, gamma, m, K0=K0, K1=K1)
        frames, weights = [Fc], [gamma]
        its, kkts, degs, convs = [], [], [], []
        if steps is None:
            steps = self.num_steps
        elif int(steps) < 0:
            raise ValueError(f"steps: must be >= 0 or None, got {steps}")
        for step in range(steps):
            F_prev = self._to_pixels(Fc, T0, T1)
            r = symmetric_epipolar_distance(x0d, x1d, F_prev)
            r = r.clamp_max(self.residual_clamp) / self.residual_clamp
            r = torch.where(m, r, zero)
            feats = torch.cat([base, r[..., None], gamma[..., None]], dim=-1)
            gamma = self.g_ref(feats, m).to(f64) * w
            if not solve_last and step == steps - 1:
                weights.append(gamma)
                break
            f0 = Fc.detach().flatten(-2) if self.solver.warm_start else None
            res = self.solver(EpipolarRows(c0, c1, gamma), f0)
            Fc = _unit_frobenius(project_rank2(res.f.to(f64).unflatten(-1, (3, 3))))
            frames.append(Fc)
            weights.append(gamma)
            its.append(res.iterations)
            kkts.append(res.kkt_residual)
            degs.append(res.degenerate)
            convs.append(res.converged & ~res.degenerate)

        b = x0.shape[0]
        dtype = x0.dtype if x0.is_floating_point() else torch.get_default_dtype()
        F_list = [self._to_pixels(Fc, T0, T1).to(dtype) for Fc in frames]
        E_list = None
        if self.mode == "essential":
            E_list = [_unit_frobenius(Ec).to(dtype) for Ec in frames]

        def stack(items: list[Tensor], dt: torch.dtype) -> Tensor:
            if items:
                return torch.stack(items, dim=1)
            return torch.zeros(b, 0, dtype=dt, device=x0.device)

        converged = torch.ones(b, dtype=torch.bool, device=x0.device)
        for c in convs:
            converged = converged & c
        return {
            "F": F_list,
            "E": E_list,
            "weights": [g.to(dtype) for g in weights],
            "iterations": stack(its, torch.int64),
            "kkt_residual": stack(kkts, f64),
            "degenerate": stack(degs, torch.bool),
            "converged": converged,
        }

    def extra_repr(self) -> str:
        return (
            f"iterations={self.iterations}, eval_iterations={self.eval_iterations}, "
            f"mode={self.mode!r}, "
            f"residual_clamp={self.residual_clamp:g}, use_tau={self.use_tau}, "
            f"tau_schema={self.tau_schema}"
        )
