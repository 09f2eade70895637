"""Per-match weight networks: masked context normalisation and a DFE-style PointNet.

Every layer is point-wise or normalises with statistics over the *valid* points only, so the
number of padded positions never changes the weights of the valid ones, in training and in
evaluation mode alike. The nets run on the packed valid points (:class:`Packing`): padding is
dropped once at the input, never enters a layer, and the output weight there is exactly 0.
"""

from __future__ import annotations

from collections.abc import Sequence

import torch
import torch.nn.functional as F
from torch import Tensor, nn

from twoview.errors import UsageError
from twoview.models.packing import Packing, check_rows
from twoview.models.set_attention import InducedSetAttention

__all__ = ["ContextNorm", "MaskedBatchNorm1d", "Packing", "WeightNet"]


def _check_feature_mask(x: Tensor, mask: Tensor) -> None:
    """Guard a (B, N, C) feature tensor against a (B, N) mask."""
    if not isinstance(x, Tensor) or x.ndim != 3:
        shape = tuple(x.shape) if isinstance(x, Tensor) else type(x).__name__
        raise ValueError(f"features: expected shape (B, N, C), got {shape}")
    if not isinstance(mask, Tensor) or mask.shape != x.shape[:2]:
        shape = tuple(mask.shape) if isinstance(mask, Tensor) else type(mask).__name__
        raise ValueError(f"mask: expected shape ({x.shape[0]}, {x.shape[1]}), got {shape}")


class _ContextNormFn(torch.autograd.Function):
    """Per-pair normalisation of packed rows with a closed-form backward.

    y = (x - mu) * s with s = (var + eps)^(-1/2) per pair; the gradient is
    dx = s * (g - mean(g) - y * mean(g * y)), the means over the rows of the pair (exact with
    eps, since var is the biased variance). One pass per term instead of autograd's graph
    through the two segment means.
    """

    @staticmethod
    def forward(ctx, x: Tensor, packing: Packing, eps: float) -> Tensor:
        pair = packing.pair
        centred = x - packing.pair_mean(x).index_select(0, pair)
        scale = torch.rsqrt(packing.pair_mean(centred.square()) + eps)  # (B, C)
        y = centred.mul_(scale.index_select(0, pair))
        ctx.packing = packing
        ctx.save_for_backward(y, scale)
        return y

    @staticmethod
    def backward(ctx, g: Tensor) -> tuple[Tensor, None, None]:
        y, scale = ctx.saved_tensors
        packing = ctx.packing
        pair = packing.pair
        g_mean = packing.pair_mean(g).index_select(0, pair)
        gy_mean = packing.pair_mean(g * y).index_select(0, pair)
        dx = (g - g_mean).sub_(y * gy_mean).mul_(scale.index_select(0, pair))
        return dx, None, None


class ContextNorm(nn.Module):
    """Context normalisation (Yi et al. 2018) over the valid points of each pair.

    y[k, c] = (x[k, c] - mu[b, c]) / sqrt(var[b, c] + eps) for the packed row k of pair b,
    with mu and var the mean and the (biased) variance over the rows of pair b. No learned
    parameters.

    Args:
        eps: added to the variance.
    """

    def __init__(self, eps: float = 1e-5) -> None:
        super().__init__()
        if eps <= 0:
            raise UsageError(f"eps: must be > 0, got {eps}")
        self.eps = float(eps)

    def forward(self, x: Tensor, packing: Packing) -> Tensor:
        """Normalise.

        Args:
            x: (K, C) packed rows (see :class:`Packing`).
            packing: the packing of the batch.

        Returns:
            (K, C) normalised rows.
        """
        check_rows(x, packing)
        return _ContextNormFn.apply(x, packing, self.eps)

    def extra_repr(self) -> str:
        return f"eps={self.eps}"


class MaskedBatchNorm1d(nn.Module):
    """BatchNorm1d whose batch statistics come from the valid points only.

    It reads the packed (K, C) valid rows of the batch (see :class:`Packing`), so a standard
    inner :class:`torch.nn.BatchNorm1d` (``self.norm``) sees exactly the valid points, with no
    gather or scatter; ``nn.SyncBatchNorm.convert_sync_batchnorm`` converts it and the
    masking still applies. With fewer than two rows in training mode the running statistics
    are used instead of batch statistics (and are not updated).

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

    def forward(self, x: Tensor) -> Tensor:
        """Normalise.

        Args:
            x: (K, C) packed valid rows.

        Returns:
            (K, C) normalised rows.
        """
        if not isinstance(x, Tensor) or x.ndim != 2:
            shape = tuple(x.shape) if isinstance(x, Tensor) else type(x).__name__
            raise ValueError(f"x: expected shape (K, C), got {shape}")
        norm = self.norm
        if self.training and x.shape[0] < 2:
            return F.batch_norm(
                x, norm.running_mean, norm.running_var, norm.weight, norm.bias,
                norm.running_mean is None, 0.0, norm.eps,
            )  # fmt: skip
        return norm(x)


class _Block(nn.Module):
    """Linear (a k=1 Conv1d's weight, no bias) -> ContextNorm -> masked BatchNorm ->
    LeakyReLU (+ skip), on packed rows."""

    def __init__(
        self, c_in: int, c_out: int, residual: bool, negative_slope: float, cn_eps: float
    ) -> None:
        super().__init__()
        # The bias would be removed by the context normalisation right after it. A k=1
        # Conv1d holds the weight (C_out, C_in, 1), the layout of earlier checkpoints.
        self.conv = nn.Conv1d(c_in, c_out, kernel_size=1, bias=False)
        self.cn = ContextNorm(cn_eps)
        self.bn = MaskedBatchNorm1d(c_out)
        self.negative_slope = float(negative_slope)
        self.residual = residual and c_in == c_out

    def forward(self, x: Tensor, packing: Packing) -> Tensor:
        y = self.cn(F.linear(x, self.conv.weight[..., 0]), packing)
        y = F.leaky_relu(self.bn(y), self.negative_slope)
        return x + y if self.residual else y

    def frozen_affine(self) -> tuple[Tensor, Tensor]:
        """The eval-mode BatchNorm as a per-channel (C,) scale and shift."""
        norm = self.bn.norm
        scale = torch.rsqrt(norm.running_var + norm.eps)
        shift = -norm.running_mean * scale
        if norm.affine:
            scale = scale * norm.weight
            shift = shift * norm.weight + norm.bias
        return scale, shift

    def inference(self, x: Tensor, bn_scale: Tensor, bn_shift: Tensor) -> Tensor:
        """The eval-mode block on the (n, C) rows of one pair, without autograd.

        Context norm and the frozen BatchNorm (``bn_scale``, ``bn_shift`` from
        :meth:`frozen_affine`) are both per-channel affine maps here, so they fold into one
        scale and shift: a single pass instead of the several of the packed training path
        (the statistics and the result are the same up to rounding).
        """
        y = F.linear(x, self.conv.weight[..., 0])
        y = y.sub_(y.mean(0))  # torch.var_mean is several times slower on CPU
        scale = torch.rsqrt(y.square().mean(0) + self.cn.eps) * bn_scale
        y = F.leaky_relu_(y.mul_(scale).add_(bn_shift), self.negative_slope)
        return y.add_(x) if self.residual else y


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
        attention_after: indices of the blocks after which an
            :class:`~twoview.models.set_attention.InducedSetAttention` layer adds global
            context across the pair's matches (empty: the plain PointNet).
        attention_inducing: inducing queries of each attention layer.
        attention_heads: heads of each attention layer.
        prior_channel: an input channel in [0, 1] that already ranks the matches (e.g. the
            matcher's confidence): its logit, times a learned scale that starts at 1, is
            added to the output logits, so the net learns a correction to that ranking
            (None: off).
    """

    def __init__(
        self,
        in_channels: int,
        widths: Sequence[int] = (128,) * 4,
        *,
        residual: bool = True,
        negative_slope: float = 0.01,
        cn_eps: float = 1e-5,
        attention_after: Sequence[int] = (),
        attention_inducing: int = 16,
        attention_heads: int = 4,
        prior_channel: int | None = None,
    ) -> None:
        super().__init__()
        widths = tuple(int(w) for w in widths)
        if in_channels < 1:
            raise UsageError(f"in_channels: must be >= 1, got {in_channels}")
        if len(widths) == 0 or min(widths) < 1:
            raise UsageError(f"widths: need at least one positive width, got {widths}")
        self.in_channels = int(in_channels)
        self.widths = widths
        chans = (self.in_channels, *widths)
        self.blocks = nn.ModuleList(
            _Block(chans[i], chans[i + 1], residual, negative_slope, cn_eps)
            for i in range(len(widths))
        )
        after = sorted({int(i) for i in attention_after})
        if after and (after[0] < 0 or after[-1] >= len(widths)):
            raise UsageError(
                f"attention_after: block indices must lie in [0, {len(widths) - 1}], got {after}"
            )
        self.attention = nn.ModuleDict(
            {str(i): InducedSetAttention(widths[i], attention_inducing, attention_heads)
             for i in after}
        )  # fmt: skip
        self.out = nn.Conv1d(widths[-1], 1, kernel_size=1)
        if prior_channel is not None and not 0 <= int(prior_channel) < self.in_channels:
            raise UsageError(f"prior_channel: must lie in [0, {self.in_channels - 1}], got "
                             f"{prior_channel}")
        self.prior_channel = None if prior_channel is None else int(prior_channel)
        self.prior_scale = nn.Parameter(torch.ones(())) if prior_channel is not None else None

    def _prior(self, x: Tensor) -> Tensor | float:
        """The prior logits of (..., C) input rows (0 when off)."""
        if self.prior_channel is None:
            return 0.0
        p = x[..., self.prior_channel].clamp(1e-4, 1 - 1e-4)
        return self.prior_scale * torch.logit(p)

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
        _check_feature_mask(features, mask)
        if features.shape[-1] != self.in_channels:
            raise ValueError(
                f"features: expected shape (B, N, {self.in_channels}), got {tuple(features.shape)}"
            )
        if self._folded_inference():
            return self._inference_logits(features, mask)
        packing = Packing.from_mask(mask)
        x = packing.pack(features).to(self.out.weight.dtype)  # (K, C)
        prior = self._prior(x)
        for i, block in enumerate(self.blocks):
            x = block(x, packing)
            if str(i) in self.attention:
                x = self.attention[str(i)](x, packing)
        logits = F.linear(x, self.out.weight[..., 0], self.out.bias)[:, 0] + prior  # (K,)
        return packing.unpack(logits)

    def _folded_inference(self) -> bool:
        """Eval mode, no autograd and frozen BatchNorm statistics everywhere."""
        return (not self.training and not torch.is_grad_enabled()
                and all(not b.bn.training and b.bn.norm.running_var is not None
                        for b in self.blocks))

    def _inference_logits(self, features: Tensor, mask: Tensor) -> Tensor:
        """:meth:`logits` pair by pair with :meth:`_Block.inference` (same outputs up to
        rounding; each pair's rows are dense, so a pair's result is independent of its
        batch)."""
        valid = mask != 0
        folds = [block.frozen_affine() for block in self.blocks]
        out = torch.zeros(mask.shape, dtype=self.out.weight.dtype, device=features.device)
        full = valid.all(1).tolist()
        for i in range(mask.shape[0]):
            idx = None if full[i] else valid[i].nonzero().squeeze(1)
            x = features[i] if idx is None else features[i].index_select(0, idx)
            if x.shape[0] == 0:
                continue
            x = x.to(self.out.weight.dtype)
            prior = self._prior(x)
            one_pair = Packing.from_mask(torch.ones(1, x.shape[0], dtype=torch.bool,
                                                    device=x.device)) if self.attention else None
            for j, (block, (bn_scale, bn_shift)) in enumerate(zip(self.blocks, folds, strict=True)):
                x = block.inference(x, bn_scale, bn_shift)
                if str(j) in self.attention:
                    x = self.attention[str(j)](x, one_pair)
            logits = F.linear(x, self.out.weight[..., 0], self.out.bias)[:, 0] + prior
            if idx is None:
                out[i] = logits
            else:
                out[i].index_copy_(0, idx, logits)
        return out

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
