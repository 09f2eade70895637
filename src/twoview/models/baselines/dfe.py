"""DFE (Ranftl & Koltun 2018) as a trainable head with the GeometryHead output contract.

Deep Fundamental Matrix Estimation: per-match weights from a softmax over the valid matches
of a weight network's logits, a Hartley-normalised weighted 8-point solve, then
``iterations`` re-weighting steps in which g_ref sees the previous weights and the clamped
symmetric epipolar distance of each match under the previous estimate. The whole unrolled
chain is differentiated (backpropagation through time); there is no IHLS solver.

The paper's "5 iterations" for DFE are read as 5 re-weighting steps *after* the
initial estimate, so the default head returns 6 estimates F_0..F_5, the same
"M refinements, M+1 estimates" convention as :class:`twoview.models.GeometryHead`.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import torch
from torch import Tensor, nn

from twoview.errors import UsageError
from twoview.geometry import symmetric_epipolar_distance, weighted_eight_point
from twoview.models.head import INIT_CHANNELS, REF_CHANNELS, check_matches, hartley_features
from twoview.models.tau_schema import check_tau_schema, resolve_tau_schema
from twoview.models.weightnet import WeightNet

__all__ = ["DFEHead", "masked_softmax"]


def masked_softmax(logits: Tensor, mask: Tensor) -> Tensor:
    """Softmax over the valid entries of each row; exactly 0 at masked entries.

    Args:
        logits: (B, N) scores.
        mask: (B, N) bool, True at valid entries.

    Returns:
        (B, N) weights summing to 1 over the valid entries of each row (a row without
        valid entries is all 0).
    """
    m = mask != 0
    neg_inf = torch.full_like(logits, float("-inf"))
    z = torch.where(m, logits, neg_inf)
    z = z - z.amax(dim=-1, keepdim=True).detach().clamp_min(-1e30)
    e = torch.where(m, torch.exp(torch.where(m, z, torch.zeros_like(z))), torch.zeros_like(z))
    return e / e.sum(dim=-1, keepdim=True).clamp_min(1e-300)


class DFEHead(nn.Module):
    """Deep Fundamental Matrix Estimation as a head with the GeometryHead contract.

    Step 0: w_0 = softmax_valid(g_init(c0, c1, tau)), F_0 = weighted 8-point(x0, x1, w_0).
    Step m = 1..M: r = symmetric epipolar distance under F_{m-1} (pixels),
    w_m = softmax_valid(g_ref(c0, c1, tau, min(r, clamp) / clamp, n * w_{m-1})) with n the
    number of valid matches (so the previous-weight feature has mean 1 whatever n is), and
    F_m = weighted 8-point(x0, x1, w_m). g_ref is shared across steps. c0, c1 are the
    Hartley-normalised (over the valid matches) coordinates; the 8-point solve Hartley-
    normalises again with the current weights (``weighted_eight_point``). Gradients flow
    through every solve and every residual (backpropagation through time).

    Args:
        g_init: weight net with ``in_channels == INIT_CHANNELS`` (8).
        g_ref: weight net with ``in_channels == REF_CHANNELS`` (10).
        iterations: number M >= 0 of re-weighting steps after F_0 (DFE: 5, so 6 estimates).
        residual_clamp: clamp (pixels) of the symmetric epipolar distance fed to g_ref.
        use_tau: feed the side features tau (zeros otherwise).
        tau_schema: channel names of the tau read (None: synthetic); ``forward`` refuses
            tau of another stated schema (:mod:`twoview.models.tau_schema`).
    """

    def __init__(
        self,
        g_init: WeightNet,
        g_ref: WeightNet,
        iterations: int = 5,
        residual_clamp: float = 25.0,
        use_tau: bool = True,
        tau_schema: Sequence[str] | None = None,
    ) -> None:
        super().__init__()
        if g_init.in_channels != INIT_CHANNELS:
            raise UsageError(f"g_init: expected in_channels={INIT_CHANNELS}, "
                             f"got {g_init.in_channels}")
        if g_ref.in_channels != REF_CHANNELS:
            raise UsageError(f"g_ref: expected in_channels={REF_CHANNELS}, got {g_ref.in_channels}")
        if iterations < 0:
            raise UsageError(f"iterations: must be >= 0, got {iterations}")
        if not residual_clamp > 0:
            raise UsageError(f"residual_clamp: must be > 0, got {residual_clamp}")
        self.g_init = g_init
        self.g_ref = g_ref
        self.iterations = int(iterations)
        self.residual_clamp = float(residual_clamp)
        self.use_tau = bool(use_tau)
        self.tau_schema = resolve_tau_schema(tau_schema)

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
    ) -> dict[str, Any]:
        """Estimate F for a padded batch of matches.

        Args:
            x0: (B, N, 2) pixel coordinates in view 0, N >= 8.
            x1: (B, N, 2) matching pixel coordinates in view 1.
            tau: (B, N, 4) side features.
            mask: (B, N) bool, True at valid matches.
            K0, K1: (B, 3, 3) intrinsics; unused (DFE is uncalibrated), accepted for the
                contract.
            tau_schema: the channel names of ``tau`` (None: not checked).

        Returns:
            dict with ``"F"``: list of M+1 (B, 3, 3) unit-Frobenius pixel F's (dtype of x0);
            ``"E"``: None; ``"weights"``: list of M+1 (B, N) softmax weights (sum 1 over the
            valid matches, exactly 0 at padding); ``"iterations"``: (B, M) int64 zeros;
            ``"kkt_residual"``: (B, M) float64 zeros; ``"degenerate"``: (B, M) bool, True
            where F_m is non-finite; ``"converged"``: (B,) bool, every F_m finite.
        """
        f64 = torch.float64
        check_matches(x0, x1, tau, mask)
        b = x0.shape[0]
        check_tau_schema(self.tau_schema, tau_schema, self.use_tau)
        m = mask != 0
        zero = torch.zeros((), dtype=f64, device=x0.device)
        x0d = torch.where(m[..., None], x0.to(f64), zero)
        x1d = torch.where(m[..., None], x1.to(f64), zero)
        base = hartley_features(x0d, x1d, tau, m, self.use_tau)  # (B, N, 8)
        count = m.sum(-1, keepdim=True).clamp_min(1).to(f64)

        w = masked_softmax(self.g_init.logits(base, m).to(f64), m)
        F = weighted_eight_point(x0d, x1d, w)
        F_list, weights = [F], [w]
        for _ in range(self.iterations):
            r = symmetric_epipolar_distance(x0d, x1d, F)
            r = torch.where(m, r.clamp_max(self.residual_clamp) / self.residual_clamp, zero)
            feats = torch.cat([base, r[..., None], (w * count)[..., None]], dim=-1)
            w = masked_softmax(self.g_ref.logits(feats, m).to(f64), m)
            F = weighted_eight_point(x0d, x1d, w)
            F_list.append(F)
            weights.append(w)

        dtype = x0.dtype if x0.is_floating_point() else torch.get_default_dtype()
        finite = torch.stack([torch.isfinite(F).flatten(1).all(1) for F in F_list], dim=1)
        k = self.iterations
        return {
            "F": [F.to(dtype) for F in F_list],
            "E": None,
            "weights": [g.to(dtype) for g in weights],
            "iterations": torch.zeros(b, k, dtype=torch.int64, device=x0.device),
            "kkt_residual": torch.zeros(b, k, dtype=f64, device=x0.device),
            "degenerate": ~finite[:, 1:],
            "converged": finite.all(1),
        }

    def extra_repr(self) -> str:
        return (f"iterations={self.iterations}, residual_clamp={self.residual_clamp:g}, "
                f"use_tau={self.use_tau}")
