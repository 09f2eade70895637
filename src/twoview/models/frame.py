"""The head's batch in its working frame, and what a start returns (the start contract)."""

from __future__ import annotations

from dataclasses import dataclass
from typing import NamedTuple

from torch import Tensor

__all__ = ["HeadFrame", "StartFit"]


@dataclass(frozen=True)
class HeadFrame:
    """A padded batch of matches in the head's working frame (built by ``GeometryHead.prepare``).

    Attributes:
        x0, x1: (B, N, 2) float64 pixel matches, 0 at padding.
        c0, c1: (B, N, 2) float64 working-frame points, c = T x (homogeneous), 0 at padding.
        T0, T1: (B, 3, 3) float64 frame transforms.
        mask: (B, N) bool, True at valid matches.
        features: (B, N, 8) float64 g_init input (frame coordinates and tau), 0 at padding.
        K0, K1: (B, 3, 3) float64 intrinsics, or None (an uncalibrated call).
    """

    x0: Tensor
    x1: Tensor
    c0: Tensor
    c1: Tensor
    T0: Tensor
    T1: Tensor
    mask: Tensor
    features: Tensor
    K0: Tensor | None
    K1: Tensor | None

    @property
    def valid(self) -> Tensor:
        """(B, N) float64 0/1 mask."""
        return self.mask.to(self.c0.dtype)

    def to_pixels(self, Fc: Tensor) -> Tensor:
        """(B, 3, 3) pixel F = T1^T Fc T0 of a frame matrix (not rescaled)."""
        return self.T1.mT @ Fc @ self.T0

    def to_frame(self, F: Tensor) -> Tensor:
        """(B, 3, 3) frame matrix T1^-T F T0^-1 of a pixel F (not rescaled)."""
        return self.T1.inverse().mT @ F @ self.T0.inverse()


class StartFit(NamedTuple):
    """A start's output.

    Attributes:
        Fc: (B, 3, 3) F_0 in the working frame, unit Frobenius norm.
        R, t: (B, 3, 3) and (B, 3) unit pose where the start fits a pose, else None.
        has_pose: (B,) bool, the pairs whose R, t are the start's own (a pair where a
            calibrated search found nothing falls back to the 8-point F_0); None with R.
        inliers: (B, N) bool, the start's consensus set where it has one, else None.
    """

    Fc: Tensor
    R: Tensor | None = None
    t: Tensor | None = None
    has_pose: Tensor | None = None
    inliers: Tensor | None = None
