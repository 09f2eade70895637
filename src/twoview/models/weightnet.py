"""Per-match weight networks: masked context normalisation and a DFE-style PointNet.

Every layer is point-wise or normalises with statistics over the *valid* points only, so the
number of padded positions never changes the weights of the valid ones, in training and in
evaluation mode alike. Padded positions are zeroed at the input of every layer and the output
weight there is exactly 0.
"""

from __future__ import annotations

from collections.abc import Sequence

import torch
import torch.nn.functional as F
from torch import Tensor, nn

__all__ = ["ContextNorm", "MaskedBatchNorm1d", "WeightNet"]


def _check_feature_mask(x: Tensor, mask: Tensor, x_name: str, layout: str) -> None:
    """Guard a (B, C, N) or (B, N, C) feature tensor against a (B, N) mask."""
    if not isinstance(x, Tensor) or x.ndim != 3:
        shape = tuple(x.shape) if isinstance(x, Tensor) else type(x).__name__
        raise ValueError(f"{x_name}: expected shape {layout}, got {shape}")
    n = x.shape[2] if layout == "(B, C, N)" else x.shape[1]
    if not isinstance(mask, Tensor) or mask.shape != (x.shape[0], n):
        shape = tuple(mask.shape) if isinstance(mask, Tensor) else type(mask).__name__
        raise ValueError(f"mask: expected shape ({x.shape[0]}, {n}), got {shape}")


class ContextNorm(nn.Module):
    """Context normalisation (Yi et al. 2018) over the valid points of each pair.

    y[b, c, n] = (x[b, c, n] - mu[b, c]) / sqrt(var[b, c] + eps) for valid n and 0 at padding,
    with mu and var the mean and the (biased) variance over the valid points of pair b.
    Padded values, even non-finite ones, never enter the statistics. No learned parameters.

    Args:
        eps: added to the variance.
    """

    def __init__(self, eps: float = 1e-5) -> None:
        super().__init__()
        if eps <= 0:
            raise ValueError(f"eps: must be > 0, got {eps}")
        self.eps = float(eps)

    def forward(self, x: Tensor, mask: Tensor) -> Tensor:
        """Normalise.

        Args:
            x: (B, C, N) features.
            mask: (B, N) bool (or 0/1), True at valid points.

        Returns:
            (B, C, N) normalised features, exactly 0 at padded points.
        """
        _check_feature_mask(x, mask, "x", "(B, C, N)")
        m = (mask != 0)[:, None, :]
        w = m.to(x.dtype)
        x = torch.where(m, x, torch.zeros_like(x))
        count = w.sum(dim=-1, keepdim=True).clamp_min(1.0)
        mean = x.sum(dim=-1, keepdim=True) / count
        centred = (x - mean) * w
        var = centred.square().sum(dim=-1, keepdim=True) / count
        return centred * torch.rsqrt(var + self.eps)

    def extra_repr(self) -> str:
        return f"eps={self.eps}"


class MaskedBatchNorm1d(nn.Module):
    """BatchNorm1d whose batch statistics come from the valid points only.

    The valid points of the whole batch are gathered to a (K, C) matrix, normalised by a
    standard inner :class:`torch.nn.BatchNorm1d` (``self.norm``) and scattered back; padded
    positions are 0 in the output. Because the inner module is a plain BatchNorm1d,
    ``nn.SyncBatchNorm.convert_sync_batchnorm`` converts it and the masking still applies.
    With fewer than two valid points in training mode the running statistics are used
    instead of batch statistics (and are not updated).

    Args:
        num_features: number C of channels.
        eps, momentum, affine, track_running_stats: as for :class:`torch.nn.BatchNorm1d`.
    """

    def __init__(
        self,
        num_features: int,
        eps: float = 1e-5,
        momentum: float | None = 0.1,
        affine: bool = True,
        track_running_stats: bool = True,
    ) -> None:
        super().__init__()
        self.norm = nn.BatchNorm1d(num_features, eps, momentum, affine, track_running_stats)

    def forward(self, x: Tensor, mask: Tensor) -> Tensor:
        """Normalise.

        Args:
            x: (B, C, N) features.
            mask: (B, N) bool (or 0/1), True at valid points.

        Returns:
            (B, C, N) normalised features, exactly 0 at padded points.
        """
        _check_feature_mask(x, mask, "x", "(B, C, N)")
        m = mask != 0
        xt = x.transpose(1, 2)  # (B, N, C)
        valid = xt[m]  # (K, C)
        norm = self.norm
        if self.training and valid.shape[0] < 2:
            y = F.batch_norm(
                valid, norm.running_mean, norm.running_var, norm.weight, norm.bias,
                norm.running_mean is None, 0.0, norm.eps,
            )  # fmt: skip
        else:
            y = norm(valid)
        out = xt.new_zeros(xt.shape).masked_scatter(m[..., None], y)
        return out.transpose(1, 2)


class _Block(nn.Module):
    """Conv1d(k=1, no bias) -> ContextNorm -> masked BatchNorm -> LeakyReLU (+ skip)."""

    def __init__(
        self, c_in: int, c_out: int, residual: bool, negative_slope: float, cn_eps: float
    ) -> None:
        super().__init__()
        # The bias would be removed by the context normalisation right after it.
        self.conv = nn.Conv1d(c_in, c_out, kernel_size=1, bias=False)
        self.cn = ContextNorm(cn_eps)
        self.bn = MaskedBatchNorm1d(c_out)
        self.act = nn.LeakyReLU(negative_slope)
        self.residual = residual and c_in == c_out

    def forward(self, x: Tensor, mask: Tensor) -> Tensor:
        y = self.act(self.bn(self.cn(self.conv(x), mask), mask))
        return x + y if self.residual else y


class WeightNet(nn.Module):
    """DFE-style per-match weight network with a sigmoid output (g_init / g_ref of IHLS).

    A stack of blocks Conv1d(k=1) -> ContextNorm -> BatchNorm1d -> LeakyReLU, one per entry
    of ``widths`` (with an identity skip connection around blocks whose input and output
    widths agree when ``residual``), then Conv1d(k=1) to one channel and a sigmoid. Both
    normalisations use only the valid points, so padding never changes valid outputs.

    Args:
        in_channels: number C of input features per match.
        widths: channel count of each block; at least one block.
        residual: add identity skips around equal-width blocks.
        negative_slope: LeakyReLU slope.
        cn_eps: ContextNorm epsilon.
    """

    def __init__(
        self,
        in_channels: int,
        widths: Sequence[int] = (128,) * 4,
        *,
        residual: bool = True,
        negative_slope: float = 0.01,
        cn_eps: float = 1e-5,
    ) -> None:
        super().__init__()
        widths = tuple(int(w) for w in widths)
        if in_channels < 1:
            raise ValueError(f"in_channels: must be >= 1, got {in_channels}")
        if len(widths) == 0 or min(widths) < 1:
            raise ValueError(f"widths: need at least one positive width, got {widths}")
        self.in_channels = int(in_channels)
        self.widths = widths
        chans = (self.in_channels, *widths)
        self.blocks = nn.ModuleList(
            _Block(chans[i], chans[i + 1], residual, negative_slope, cn_eps)
            for i in range(len(widths))
        )
        self.out = nn.Conv1d(widths[-1], 1, kernel_size=1)

    def logits(self, features: Tensor, mask: Tensor) -> Tensor:
        """The pre-sigmoid output: what :meth:`forward` passes through the sigmoid.

        Taking log(w / (1 - w)) of the weights instead would lose precision where the
        sigmoid saturates.

        Args:
            features: (B, N, C) per-match features (values at padding are ignored).
            mask: (B, N) bool (or 0/1), True at valid matches.

        Returns:
            (B, N) logits, exactly 0 at padded matches; dtype of the parameters.
        """
        _check_feature_mask(features, mask, "features", "(B, N, C)")
        if features.shape[-1] != self.in_channels:
            raise ValueError(
                f"features: expected shape (B, N, {self.in_channels}), got {tuple(features.shape)}"
            )
        m = mask != 0
        dtype = self.out.weight.dtype
        x = torch.where(m[..., None], features.to(dtype), torch.zeros((), dtype=dtype))
        x = x.transpose(1, 2)  # (B, C, N)
        for block in self.blocks:
            x = block(x, m)
        logits = self.out(x)[:, 0]  # (B, N)
        return torch.where(m, logits, torch.zeros_like(logits))

    def forward(self, features: Tensor, mask: Tensor) -> Tensor:
        """Predict one weight per match: the sigmoid of :meth:`logits`.

        Args:
            features: (B, N, C) per-match features (values at padding are ignored).
            mask: (B, N) bool (or 0/1), True at valid matches.

        Returns:
            (B, N) weights in (0, 1), exactly 0 at padded matches; dtype of the parameters.
        """
        logits = self.logits(features, mask)
        return torch.where(mask != 0, torch.sigmoid(logits), torch.zeros_like(logits))
