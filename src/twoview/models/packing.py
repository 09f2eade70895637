"""Packed valid rows of a padded (B, N) batch of matches, shared by the weight nets' layers."""

from __future__ import annotations

from dataclasses import dataclass

import torch
from torch import Tensor

__all__ = ["Packing", "check_rows"]


def check_rows(x: Tensor, packing: Packing) -> None:
    """Guard (K, C) packed rows against their packing."""
    if not isinstance(x, Tensor) or x.ndim != 2 or x.shape[0] != packing.index.shape[0]:
        shape = tuple(x.shape) if isinstance(x, Tensor) else type(x).__name__
        raise ValueError(f"x: expected shape ({packing.index.shape[0]}, C), got {shape}")


@dataclass(frozen=True)
class Packing:
    """The valid points of a padded (B, N) batch as K packed rows, in row-major order.

    The weight nets run on the packed (K, C) rows only: every point-wise layer is one matrix
    product over the K valid points, batch statistics are plain BatchNorm statistics over the
    rows, and per-pair statistics are segment sums over ``pair``. Padding is dropped once on
    the way in (:meth:`pack`) and zero-filled once on the way out (:meth:`unpack`).

    Attributes:
        index: (K,) int64 flat indices b * N + n of the valid points.
        pair: (K,) int64 pair b of each row (non-decreasing).
        count: (B, 1) int64 valid points per pair, at least 1 (an empty pair has no rows).
        shape: (B, N).
    """

    index: Tensor
    pair: Tensor
    count: Tensor
    shape: tuple[int, int]

    @classmethod
    def from_mask(cls, mask: Tensor) -> Packing:
        """Packing of a (B, N) bool (or 0/1) mask, True at valid points."""
        if not isinstance(mask, Tensor) or mask.ndim != 2:
            shape = tuple(mask.shape) if isinstance(mask, Tensor) else type(mask).__name__
            raise ValueError(f"mask: expected shape (B, N), got {shape}")
        m = mask != 0
        b, n = m.shape
        index = m.reshape(-1).nonzero().squeeze(1)
        count = m.sum(-1, keepdim=True).clamp_min(1)
        return cls(index, torch.div(index, n, rounding_mode="floor"), count, (b, n))

    def pack(self, x: Tensor) -> Tensor:
        """(B, N, C) -> (K, C) valid rows (values at padding never enter)."""
        b, n = self.shape
        if x.ndim != 3 or x.shape[:2] != (b, n):
            raise ValueError(f"x: expected shape ({b}, {n}, C), got {tuple(x.shape)}")
        return x.reshape(b * n, x.shape[-1]).index_select(0, self.index)

    def unpack(self, y: Tensor) -> Tensor:
        """(K,) -> (B, N), 0 at padding."""
        b, n = self.shape
        return y.new_zeros(b * n).index_copy(0, self.index, y).reshape(b, n)

    def pair_mean(self, x: Tensor) -> Tensor:
        """(K, C) -> (B, C) mean of the rows of each pair."""
        sums = x.new_zeros(self.shape[0], x.shape[1]).index_add(0, self.pair, x)
        return sums / self.count.to(x.dtype)
