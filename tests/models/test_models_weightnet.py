"""Tests of twoview.models.weightnet: masked context / batch normalisation and WeightNet."""

from __future__ import annotations

import copy

import pytest
import torch
from torch import nn

from twoview.models import ContextNorm, MaskedBatchNorm1d, WeightNet

pytestmark = pytest.mark.usefixtures("one_thread")


def _mask(lengths: list[int], n: int) -> torch.Tensor:
    return torch.arange(n)[None, :] < torch.tensor(lengths)[:, None]


class TestContextNorm:
    def test_masked_statistics(self):
        torch.manual_seed(0)
        x = torch.randn(3, 5, 12, dtype=torch.float64) * 4.0 + 7.0
        mask = _mask([12, 7, 9], 12)
        x_garbage = x.clone()
        x_garbage[~mask[:, None, :].expand_as(x)] = float("nan")
        y = ContextNorm(eps=1e-9)(x_garbage, mask)
        assert bool(torch.isfinite(y).all())
        assert bool((y[~mask[:, None, :].expand_as(y)] == 0).all())
        for b, n in enumerate([12, 7, 9]):
            valid = y[b, :, :n]
            torch.testing.assert_close(
                valid.mean(-1), torch.zeros(5, dtype=torch.float64), atol=1e-12, rtol=0
            )
            torch.testing.assert_close(
                valid.var(-1, unbiased=False), torch.ones(5, dtype=torch.float64), atol=1e-6, rtol=0
            )
            # Same as normalising the valid points alone.
            ref = x[b, :, :n]
            ref = (ref - ref.mean(-1, keepdim=True)) / (
                ref.var(-1, unbiased=False, keepdim=True) + 1e-9
            ).sqrt()
            torch.testing.assert_close(valid, ref)

    def test_shape_guards(self):
        cn = ContextNorm()
        with pytest.raises(ValueError, match="mask"):
            cn(torch.zeros(2, 3, 4), torch.ones(2, 5, dtype=torch.bool))
        with pytest.raises(ValueError, match="x"):
            cn(torch.zeros(2, 3), torch.ones(2, 3, dtype=torch.bool))


class TestMaskedBatchNorm:
    def test_all_valid_equals_batchnorm(self):
        torch.manual_seed(1)
        x = torch.randn(2, 4, 6)
        ref, bn = nn.BatchNorm1d(4), MaskedBatchNorm1d(4)
        y = bn(x, torch.ones(2, 6, dtype=torch.bool))
        torch.testing.assert_close(y, ref(x))
        torch.testing.assert_close(bn.norm.running_mean, ref.running_mean)
        torch.testing.assert_close(bn.norm.running_var, ref.running_var)

    def test_padding_not_in_statistics(self):
        torch.manual_seed(2)
        x = torch.randn(2, 4, 8)
        mask = _mask([8, 3], 8)
        bn = MaskedBatchNorm1d(4, affine=False)
        y = bn(x, mask)
        valid = y.transpose(1, 2)[mask]  # (11, 4)
        torch.testing.assert_close(valid.mean(0), torch.zeros(4), atol=1e-6, rtol=0)
        assert bool((y.transpose(1, 2)[~mask] == 0).all())


class TestWeightNet:
    def test_sync_batchnorm_conversion_keeps_masking(self):
        torch.manual_seed(6)
        net = WeightNet(6, (8, 8))
        synced = nn.SyncBatchNorm.convert_sync_batchnorm(copy.deepcopy(net))
        assert any(isinstance(m, nn.SyncBatchNorm) for m in synced.modules())
        feats, mask = torch.randn(2, 10, 6), _mask([10, 6], 10)
        torch.testing.assert_close(synced(feats, mask), net(feats, mask))

    def test_range_and_zero_at_padding(self):
        torch.manual_seed(3)
        net = WeightNet(6, (16, 16, 16))
        mask = _mask([20, 11], 20)
        w = net(torch.randn(2, 20, 6), mask)
        assert w.shape == (2, 20)
        assert bool(((w[mask] > 0) & (w[mask] < 1)).all())
        assert bool((w[~mask] == 0).all())

    @pytest.mark.parametrize("train", [False, True], ids=["eval", "train"])
    def test_padding_invariance(self, train: bool):
        """The same pairs with extra (garbage) padding give the same weights and BN updates."""
        torch.manual_seed(4)
        net = WeightNet(6, (16, 16), residual=True).train(train)
        if not train:  # non-trivial running statistics
            with torch.no_grad():
                for module in net.modules():
                    if isinstance(module, nn.BatchNorm1d):
                        module.running_mean.uniform_(-0.5, 0.5)
                        module.running_var.uniform_(0.5, 2.0)
        feats = torch.randn(2, 15, 6)
        mask = _mask([15, 9], 15)
        padded = torch.cat([feats, torch.full((2, 10, 6), float("nan"))], dim=1)
        padded[1, 9:15] = 1e6  # padding inside the original length too
        mask_p = torch.cat([mask, torch.zeros(2, 10, dtype=torch.bool)], dim=1)
        net_a, net_b = copy.deepcopy(net), copy.deepcopy(net)
        w = net_a(feats, mask)
        w_p = net_b(padded, mask_p)
        torch.testing.assert_close(w_p[:, :15], w, atol=1e-6, rtol=1e-5)
        assert bool((w_p[~mask_p] == 0).all())
        for a, b in zip(net_a.buffers(), net_b.buffers(), strict=True):
            torch.testing.assert_close(a, b, atol=1e-6, rtol=1e-5)

    def test_finite_gradients_with_garbage_padding(self):
        torch.manual_seed(5)
        net = WeightNet(6, (8, 8))
        feats = torch.randn(2, 12, 6)
        feats[1, 8:] = float("nan")
        feats.requires_grad_(True)
        w = net(feats, _mask([12, 8], 12))
        (w * torch.randn_like(w)).sum().backward()
        for name, param in net.named_parameters():
            assert param.grad is not None and bool(torch.isfinite(param.grad).all()), name
        assert bool(torch.isfinite(feats.grad).all())
        assert bool((feats.grad[1, 8:] == 0).all())

    def test_guards(self):
        net = WeightNet(6, (8,))
        with pytest.raises(ValueError, match="features"):
            net(torch.zeros(2, 10, 5), torch.ones(2, 10, dtype=torch.bool))
        with pytest.raises(ValueError, match="mask"):
            net(torch.zeros(2, 10, 6), torch.ones(2, 9, dtype=torch.bool))
        with pytest.raises(ValueError, match="widths"):
            WeightNet(6, ())
