"""Global context across the matches of a pair: induced set attention on packed rows.

Context normalisation shares only the first two moments of the matches' features. An
induced set attention block (Lee et al. 2019, "Set Transformer") lets each match see a
learned summary of the others: M inducing queries attend to the pair's matches, then every
match attends to the M summaries. Cost and memory are O(N * M) per pair instead of the
O(N^2) of full self-attention, which matters at thousands of matches per pair on CPU.
"""

from __future__ import annotations

import math

import torch
import torch.nn.functional as F
from torch import Tensor, nn

from twoview.errors import UsageError
from twoview.models.packing import Packing, check_rows

__all__ = ["InducedSetAttention"]


class InducedSetAttention(nn.Module):
    """y = x + W_o · attend(x, attend(inducing, x)) over the valid rows of each pair.

    Multi-head dot-product attention in two steps: the ``num_inducing`` learned queries
    attend to the pair's matches (padding masked out), giving (M, C) summaries; each match
    then attends to those summaries. The output projection starts at zero, so a fresh layer
    is the identity and a trained net without it is recovered exactly.

    Args:
        channels: feature width C (divisible by ``num_heads``).
        num_inducing: number M of inducing queries.
        num_heads: attention heads.
    """

    def __init__(self, channels: int, num_inducing: int = 16, num_heads: int = 4) -> None:
        super().__init__()
        if channels < 1 or num_inducing < 1 or num_heads < 1:
            raise UsageError(
                f"channels, num_inducing, num_heads: must be >= 1, got "
                f"{channels}, {num_inducing}, {num_heads}"
            )
        if channels % num_heads:
            raise UsageError(f"channels: {channels} is not divisible by num_heads={num_heads}")
        self.channels, self.num_heads = int(channels), int(num_heads)
        self.inducing = nn.Parameter(torch.randn(num_inducing, channels) / math.sqrt(channels))
        self.pool_kv = nn.Linear(channels, 2 * channels, bias=False)
        self.summary = nn.Linear(channels, channels)
        self.query = nn.Linear(channels, channels, bias=False)
        self.broadcast_kv = nn.Linear(channels, 2 * channels, bias=False)
        self.out = nn.Linear(channels, channels)
        nn.init.zeros_(self.out.weight)
        nn.init.zeros_(self.out.bias)

    def _heads(self, x: Tensor) -> Tensor:
        """(B, L, C) -> (B, H, L, C / H)."""
        b, n, _ = x.shape
        return x.reshape(b, n, self.num_heads, -1).transpose(1, 2)

    def forward(self, x: Tensor, packing: Packing) -> Tensor:
        """Add the global context to each row.

        Args:
            x: (K, C) packed rows (see :class:`~twoview.models.packing.Packing`).
            packing: the packing of the batch.

        Returns:
            (K, C) rows.
        """
        check_rows(x, packing)
        if x.shape[1] != self.channels:
            raise ValueError(f"x: expected {self.channels} channels, got {x.shape[1]}")
        b, n = packing.shape
        dense = x.new_zeros(b * n, self.channels).index_copy(0, packing.index, x)
        dense = dense.reshape(b, n, self.channels)
        valid = torch.zeros(b * n, dtype=torch.bool, device=x.device)
        valid = valid.index_fill(0, packing.index, True).reshape(b, 1, 1, n)
        # A pair without rows attends to its padding (never read back) instead of to nothing,
        # which would be NaN.
        valid = valid | ~valid.any(-1, keepdim=True)

        key, value = self.pool_kv(dense).chunk(2, dim=-1)
        queries = self.inducing.to(x.dtype).expand(b, -1, -1)
        pooled = F.scaled_dot_product_attention(
            self._heads(queries), self._heads(key), self._heads(value), attn_mask=valid
        )  # (B, H, M, C / H)
        summaries = self.summary(pooled.transpose(1, 2).reshape(b, -1, self.channels))

        key, value = self.broadcast_kv(summaries).chunk(2, dim=-1)
        context = F.scaled_dot_product_attention(
            self._heads(self.query(dense)), self._heads(key), self._heads(value)
        )  # (B, H, N, C / H)
        context = context.transpose(1, 2).reshape(b * n, self.channels)
        return x + self.out(context.index_select(0, packing.index))

    def extra_repr(self) -> str:
        m = self.inducing.shape[0]
        return f"channels={self.channels}, num_inducing={m}, num_heads={self.num_heads}"
