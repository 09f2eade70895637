"""Tests of twoview.models.weightnet: masked context / batch normalisation and WeightNet."""

from __future__ import annotations

import copy

import pytest
import torch
from torch import nn
from torch.nn import functional as F

from twoview.errors import UsageError
from twoview.models import ContextNorm, MaskedBatchNorm1d, Packing, WeightNet

pytestmark = pytest.mark.usefixtures("one_thread")


def _mask(lengths: list[int], n: int) -> torch.Tensor:
    return torch.arange(n)[None, :] < torch.tensor(lengths)[:, None]


def _rows(x: torch.Tensor, mask: torch.Tensor) -> tuple[torch.Tensor, Packing]:
    """(B, C, N) features -> their packed (K, C) valid rows and the packing."""
    packing = Packing.from_mask(mask)
    return packing.pack(x.transpose(1, 2)), packing


class TestPacking:
    def test_pack_unpack_round_trip(self):
        mask = _mask([4, 0, 2], 5)
        mask[0, 1] = False
        packing = Packing.from_mask(mask)
        assert packing.index.tolist() == [0, 2, 3, 10, 11]
        assert packing.pair.tolist() == [0, 0, 0, 2, 2]
        assert packing.count[:, 0].tolist() == [3, 1, 2]  # an empty pair counts 1
        x = torch.arange(15.0).reshape(3, 5, 1)
        assert packing.pack(x)[:, 0].tolist() == [0.0, 2.0, 3.0, 10.0, 11.0]
        back = packing.unpack(packing.pack(x)[:, 0])
        assert bool((back == torch.where(mask, x[..., 0], 0.0)).all())

    def test_guards(self):
        with pytest.raises(ValueError, match="mask"):
            Packing.from_mask(torch.ones(3, dtype=torch.bool))
        with pytest.raises(ValueError, match="x"):
            Packing.from_mask(torch.ones(2, 3, dtype=torch.bool)).pack(torch.zeros(2, 4, 1))


class TestContextNorm:
    def test_masked_statistics(self):
        torch.manual_seed(0)
        x = torch.randn(3, 5, 12, dtype=torch.float64) * 4.0 + 7.0
        mask = _mask([12, 7, 9], 12)
        x_garbage = x.clone()
        x_garbage[~mask[:, None, :].expand_as(x)] = float("nan")
        rows, packing = _rows(x_garbage, mask)
        y = ContextNorm(eps=1e-9)(rows, packing)
        assert bool(torch.isfinite(y).all())
        for b, n in enumerate([12, 7, 9]):
            valid = y[packing.pair == b].T  # (C, n)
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

    def test_closed_form_backward(self):
        torch.manual_seed(7)
        mask = _mask([7, 3, 5], 7)
        rows, packing = _rows(torch.randn(3, 4, 7, dtype=torch.float64), mask)
        rows.requires_grad_(True)
        assert torch.autograd.gradcheck(lambda r: ContextNorm(1e-3)(r, packing), (rows,))

    def test_shape_guards(self):
        cn = ContextNorm()
        packing = Packing.from_mask(torch.ones(2, 5, dtype=torch.bool))
        with pytest.raises(ValueError, match="x"):
            cn(torch.zeros(9, 3), packing)
        with pytest.raises(ValueError, match="x"):
            cn(torch.zeros(2, 3, 5), packing)


class TestMaskedBatchNorm:
    def test_all_valid_equals_batchnorm(self):
        torch.manual_seed(1)
        x = torch.randn(2, 4, 6)
        ref, bn = nn.BatchNorm1d(4), MaskedBatchNorm1d(4)
        rows, packing = _rows(x, torch.ones(2, 6, dtype=torch.bool))
        y = bn(rows)
        torch.testing.assert_close(packing.pack(ref(x).transpose(1, 2)), y)
        torch.testing.assert_close(bn.norm.running_mean, ref.running_mean)
        torch.testing.assert_close(bn.norm.running_var, ref.running_var)

    def test_padding_not_in_statistics(self):
        torch.manual_seed(2)
        x = torch.randn(2, 4, 8)
        x[1, :, 3:] = float("nan")
        rows, _ = _rows(x, _mask([8, 3], 8))
        y = MaskedBatchNorm1d(4, affine=False)(rows)  # (11, 4)
        assert y.shape == (11, 4)
        torch.testing.assert_close(y.mean(0), torch.zeros(4), atol=1e-6, rtol=0)

    def test_guard(self):
        with pytest.raises(ValueError, match="x"):
            MaskedBatchNorm1d(4)(torch.zeros(2, 4, 3))


def _reference_logits(net: WeightNet, features: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
    """The gather/scatter WeightNet (before packing): (B, C, N) layout, ContextNorm with
    masked sums, BatchNorm on the gathered valid points scattered back, the k=1 convs."""
    m = mask[:, None, :]
    x = torch.where(mask[..., None], features, 0.0).transpose(1, 2)
    for block in net.blocks:
        y = F.conv1d(x, block.conv.weight)
        w = m.to(y.dtype)
        y = torch.where(m, y, 0.0)
        count = w.sum(-1, keepdim=True).clamp_min(1.0)
        centred = (y - y.sum(-1, keepdim=True) / count) * w
        y = centred * torch.rsqrt(centred.square().sum(-1, keepdim=True) / count + block.cn.eps)
        yt = y.transpose(1, 2)
        valid = block.bn.norm(yt[mask])
        y = yt.new_zeros(yt.shape).masked_scatter(mask[..., None], valid).transpose(1, 2)
        y = F.leaky_relu(y, block.negative_slope)
        x = x + y if block.residual else y
    return torch.where(mask, F.conv1d(x, net.out.weight, net.out.bias)[:, 0], 0.0)


class TestWeightNet:
    @pytest.mark.parametrize("train", [True, False], ids=["train", "eval"])
    def test_equals_gather_scatter_reference(self, train: bool):
        """Packed rows give the gather/scatter net's weights, gradients and BatchNorm
        updates to 1e-12 in float64 (pairs of 8+ valid points, holes inside pairs)."""
        torch.manual_seed(8)
        net = WeightNet(10, (32, 32, 16)).double().train(train)
        mask = _mask([40, 17, 29, 8], 40)
        mask[2, 5] = mask[0, 11] = False
        feats = torch.randn(4, 40, 10, dtype=torch.float64)
        feats[~mask] = float("nan")
        cot = torch.randn(4, 40, dtype=torch.float64)
        ref_net = copy.deepcopy(net)
        grads = []
        def reference(f: torch.Tensor, m: torch.Tensor) -> torch.Tensor:
            return _reference_logits(ref_net, f, m)

        for model, fn in ((net, net.logits), (ref_net, reference)):
            x = feats.clone().requires_grad_(True)
            out = fn(x, mask)
            (out * cot).sum().backward()
            grads.append((out, torch.nan_to_num(x.grad), [p.grad for p in model.parameters()]))
        (out, gx, gp), (ref_out, ref_gx, ref_gp) = grads
        torch.testing.assert_close(out, ref_out, atol=1e-12, rtol=0)
        torch.testing.assert_close(gx, ref_gx, atol=1e-12, rtol=0)
        for g, ref_g in zip(gp, ref_gp, strict=True):
            torch.testing.assert_close(g, ref_g, atol=1e-12, rtol=1e-12)
        for a, b in zip(net.buffers(), ref_net.buffers(), strict=True):
            torch.testing.assert_close(a, b, atol=1e-12, rtol=0)

    def test_folded_inference_equals_the_reference(self):
        """Eval mode without autograd folds ContextNorm and BatchNorm into one affine map per
        block and runs pair by pair: same weights as the gather/scatter net to 1e-12 in
        float64 (holes, NaN padding, non-trivial running statistics and affine terms), and
        a pair's weights do not depend on its batch, bit for bit."""
        torch.manual_seed(9)
        net = WeightNet(10, (32, 32, 16)).double().eval()
        with torch.no_grad():
            for module in net.modules():
                if isinstance(module, nn.BatchNorm1d):
                    module.running_mean.uniform_(-0.5, 0.5)
                    module.running_var.uniform_(0.5, 2.0)
                    module.weight.uniform_(0.5, 1.5)
                    module.bias.uniform_(-0.2, 0.2)
        mask = _mask([40, 17, 29, 8], 40)
        mask[2, 5] = mask[0, 11] = False
        feats = torch.randn(4, 40, 10, dtype=torch.float64) + 3.0  # off-centre channels
        feats[~mask] = float("nan")
        with torch.no_grad():
            assert net._folded_inference()
            fast = net.logits(feats, mask)
            alone = net.logits(feats[2:3], mask[2:3])
        ref = _reference_logits(net, feats, mask)
        torch.testing.assert_close(fast, ref, atol=1e-12, rtol=0)
        assert torch.equal(alone[0], fast[2])
        assert not net.train()._folded_inference()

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


class TestPriorChannel:
    def _net(self) -> WeightNet:
        torch.manual_seed(0)
        return WeightNet(6, (8, 8), prior_channel=2).double()

    @pytest.mark.parametrize("folded", [False, True])
    def test_a_silent_net_returns_the_priors_logit(self, folded: bool):
        net = self._net().eval()
        with torch.no_grad():
            net.out.weight.zero_()
            net.out.bias.zero_()
        x = torch.rand(2, 7, 6, dtype=torch.float64)
        x[0, 0, 2] = 1.0  # clamped, not an infinite logit
        mask = _mask([7, 4], 7)
        with torch.set_grad_enabled(not folded):
            logits = net.logits(x, mask)
        expected = torch.logit(x[..., 2].clamp(1e-4, 1 - 1e-4)) * mask
        torch.testing.assert_close(logits.detach(), expected)
        assert torch.isfinite(logits).all()

    def test_the_scale_learns(self):
        net = self._net().train()
        x, mask = torch.rand(2, 7, 6, dtype=torch.float64), _mask([7, 4], 7)
        net(x, mask).sum().backward()
        assert net.prior_scale.grad is not None and net.prior_scale.grad.abs() > 0

    def test_guard(self):
        with pytest.raises(UsageError, match=r"prior_channel: must lie in \[0, 5\]"):
            WeightNet(6, (8,), prior_channel=6)
