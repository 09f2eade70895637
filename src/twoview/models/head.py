"""The learned geometry head of IHLS: g_init + a start F_0, then M x (g_ref + IHLS).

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

from twoview.errors import UsageError
from twoview.geometry import (
    normalize_points,
    project_rank2,
    symmetric_epipolar_distance,
)
from twoview.models.frame import HeadFrame, StartFit
from twoview.models.solver import IHLSSolver
from twoview.models.start import EightPointStart
from twoview.models.tau_schema import check_tau_schema, resolve_tau_schema
from twoview.models.weightnet import WeightNet
from twoview.ops import EpipolarRows, IHLSResult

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
    """Learned outlier-robust two-view geometry: a start F_0, then M IHLS refinements.

    The head exposes its parts, which :meth:`forward` (the training loop) and the learned
    estimator's test-time schedule (``twoview.estimators.LearnedEstimator``) compose:

    * :meth:`prepare`: the checked batch in the working frame (:class:`HeadFrame`);
    * :meth:`start_weights`: gamma_0 = g_init(c0, c1, tau);
    * :attr:`start`: F_0 from gamma_0 (:mod:`twoview.models.start`);
    * :meth:`reweight`: gamma_m = g_ref(c0, c1, tau, min(r, clamp) / clamp, gamma_{m-1})
      with r the symmetric epipolar distance (pixels) of the matches under a given F;
    * :meth:`fit`: f = IHLS on the epipolar rows gamma_m kron(c1h, c0h), started from the
      gamma-weighted least-squares solution (or from the previous estimate if
      ``solver.warm_start``), projected to rank 2.

    Gradients flow into both nets through the IHLS backward, the start's weighted fit (not
    through a PoseLib search) and the residual input of g_ref.

    Args:
        g_init: weight net with ``in_channels == INIT_CHANNELS`` (8).
        g_ref: weight net with ``in_channels == REF_CHANNELS`` (10).
        solver: the IHLS solver of the refinement steps.
        iterations: number M >= 0 of refinement steps of :meth:`forward`.
        mode: "fundamental" (uncalibrated, Hartley frame) or "essential" (K-normalised frame;
            K0, K1 required).
        residual_clamp: clamp (pixels) of the symmetric epipolar distance fed to g_ref, which
            sees it rescaled to [0, 1].
        use_tau: feed the side features tau; when False they are replaced by zeros (the
            "no side features" ablation; channel counts stay the same).
        start: the start module (``model/start``); None: :class:`EightPointStart`, the
            paper's gamma_0-weighted 8-point fit.
        tau_schema: the 4 channel names of the tau this head reads (see
            :mod:`twoview.models.tau_schema`); None: the synthetic schema (also what a
            checkpoint without it gets). :meth:`prepare` refuses tau of another schema.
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
        start: nn.Module | None = None,
        tau_schema: Sequence[str] | None = None,
    ) -> None:
        super().__init__()
        if getattr(g_init, "in_channels", INIT_CHANNELS) != INIT_CHANNELS:
            raise UsageError(
                f"g_init: expected in_channels={INIT_CHANNELS}, got {g_init.in_channels}"
            )
        if getattr(g_ref, "in_channels", REF_CHANNELS) != REF_CHANNELS:
            raise UsageError(f"g_ref: expected in_channels={REF_CHANNELS}, got {g_ref.in_channels}")
        if iterations < 0:
            raise UsageError(f"iterations: must be >= 0, got {iterations}")
        if mode not in ("fundamental", "essential"):
            raise UsageError(f"mode: must be 'fundamental' or 'essential', got {mode!r}")
        if not residual_clamp > 0:
            raise UsageError(f"residual_clamp: must be > 0, got {residual_clamp}")
        self.g_init = g_init
        self.g_ref = g_ref
        self.solver = solver
        self.iterations = int(iterations)
        self.mode = mode
        self.residual_clamp = float(residual_clamp)
        self.use_tau = bool(use_tau)
        self.start = EightPointStart() if start is None else start
        self.tau_schema = resolve_tau_schema(tau_schema)

    # ------------------------------------------------------------------ parts
    def prepare(
        self, x0: Tensor, x1: Tensor, tau: Tensor, mask: Tensor, K0: Tensor | None = None,
        K1: Tensor | None = None, *, tau_schema: Any = None,
    ) -> HeadFrame:
        """Check a padded batch and move it to the working frame.

        Args:
            x0: (B, N, 2) pixel coordinates in view 0, N >= 8.
            x1: (B, N, 2) matching pixel coordinates in view 1.
            tau: (B, N, 4) side features of the matches.
            mask: (B, N) bool, True at valid (non-padded) matches.
            K0, K1: (B, 3, 3) intrinsics; required in essential mode and by a calibrated
                start.
            tau_schema: the channel names of ``tau`` (one tuple, or a list with one per
                pair); None: not stated, not checked.

        Raises:
            ValueError: malformed inputs, or a stated ``tau_schema`` that is not the head's.
        """
        check_matches(x0, x1, tau, mask)
        b = x0.shape[0]
        for name, K in (("K0", K0), ("K1", K1)):
            if K is None and self.mode == "essential":
                raise ValueError(f"{name}: required in essential mode")
            if K is not None and tuple(K.shape) != (b, 3, 3):
                raise ValueError(f"{name}: expected shape ({b}, 3, 3), got {tuple(K.shape)}")
        check_tau_schema(self.tau_schema, tau_schema, self.use_tau)
        f64 = torch.float64
        m = mask != 0
        zero = torch.zeros((), dtype=f64, device=x0.device)
        # Padded entries never reach the geometry (even non-finite ones).
        x0d = torch.where(m[..., None], x0.to(f64), zero)
        x1d = torch.where(m[..., None], x1.to(f64), zero)
        K0d = None if K0 is None else K0.to(f64)
        K1d = None if K1 is None else K1.to(f64)
        if self.mode == "essential":
            T0, T1 = torch.linalg.inv(K0d), torch.linalg.inv(K1d)
            c0, c1 = _apply_h(T0, x0d), _apply_h(T1, x1d)
        else:
            c0, T0 = normalize_points(x0d, m.to(f64))
            c1, T1 = normalize_points(x1d, m.to(f64))
        c0 = torch.where(m[..., None], c0, zero)
        c1 = torch.where(m[..., None], c1, zero)
        return HeadFrame(x0d, x1d, c0, c1, T0, T1, m, match_features(c0, c1, tau, m, self.use_tau),
                         K0d, K1d)

    def start_weights(self, frame: HeadFrame) -> Tensor:
        """gamma_0 = g_init of the matches, (B, N) float64 in (0, 1), 0 at padding."""
        return self.g_init(frame.features, frame.mask).to(torch.float64) * frame.valid

    def reweight(self, frame: HeadFrame, F: Tensor, gamma: Tensor) -> Tensor:
        """One g_ref step: the weights (B, N) from the residuals under the pixel F (B, 3, 3)
        and the previous weights ``gamma`` (B, N)."""
        r = symmetric_epipolar_distance(frame.x0, frame.x1, F.to(torch.float64))
        r = torch.where(frame.mask, r.clamp_max(self.residual_clamp) / self.residual_clamp, 0.0)
        feats = torch.cat([frame.features, r[..., None], gamma[..., None]], dim=-1)
        return self.g_ref(feats, frame.mask).to(torch.float64) * frame.valid

    def fit(self, frame: HeadFrame, gamma: Tensor, Fc: Tensor | None = None
            ) -> tuple[Tensor, IHLSResult]:
        """The IHLS fit with the weights ``gamma`` (B, N): the (B, 3, 3) rank-2, unit frame
        matrix and the solver's result. ``Fc``: the previous frame estimate, the solver's
        start when ``solver.warm_start``."""
        f0 = Fc.detach().flatten(-2) if (self.solver.warm_start and Fc is not None) else None
        res = self.solver(EpipolarRows(frame.c0, frame.c1, gamma), f0)
        return _unit_frobenius(project_rank2(res.f.to(torch.float64).unflatten(-1, (3, 3)))), res

    def to_pixels(self, frame: HeadFrame, Fc: Tensor) -> Tensor:
        """The unit-Frobenius (B, 3, 3) pixel F of a frame matrix."""
        return _unit_frobenius(frame.to_pixels(Fc))

    # ------------------------------------------------------------------ training loop
    def forward(
        self, x0: Tensor, x1: Tensor, tau: Tensor, mask: Tensor, K0: Tensor | None = None,
        K1: Tensor | None = None, *, tau_schema: Any = None,
    ) -> dict[str, Any]:
        """The training loop: the start, then M = :attr:`iterations` x (reweight, fit).

        Args: see :meth:`prepare`.

        Returns:
            dict with
            ``"F"``: list of M+1 (B, 3, 3) fundamental matrices in pixels, x1^T F x0 = 0,
            unit Frobenius norm, dtype of ``x0``;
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
        frame = self.prepare(x0, x1, tau, mask, K0, K1, tau_schema=tau_schema)
        gamma = self.start_weights(frame)
        fit: StartFit = self.start(frame, gamma)
        Fc = fit.Fc
        frames, weights, results = [Fc], [gamma], []
        for _ in range(self.iterations):
            gamma = self.reweight(frame, self.to_pixels(frame, Fc), gamma)
            Fc, res = self.fit(frame, gamma, Fc)
            frames.append(Fc)
            weights.append(gamma)
            results.append(res)

        b = x0.shape[0]
        dtype = x0.dtype if x0.is_floating_point() else torch.get_default_dtype()

        def stack(items: list[Tensor], dt: torch.dtype) -> Tensor:
            if items:
                return torch.stack(items, dim=1)
            return torch.zeros(b, 0, dtype=dt, device=x0.device)

        converged = torch.ones(b, dtype=torch.bool, device=x0.device)
        for res in results:
            converged = converged & res.converged & ~res.degenerate
        return {
            "F": [self.to_pixels(frame, Fc).to(dtype) for Fc in frames],
            "E": ([_unit_frobenius(Fc).to(dtype) for Fc in frames]
                  if self.mode == "essential" else None),
            "weights": [g.to(dtype) for g in weights],
            "iterations": stack([r.iterations for r in results], torch.int64),
            "kkt_residual": stack([r.kkt_residual for r in results], torch.float64),
            "degenerate": stack([r.degenerate for r in results], torch.bool),
            "converged": converged,
        }

    def extra_repr(self) -> str:
        return (f"iterations={self.iterations}, mode={self.mode!r}, "
                f"residual_clamp={self.residual_clamp:g}, use_tau={self.use_tau}, "
                f"tau_schema={self.tau_schema}")
