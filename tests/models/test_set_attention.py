"""Tests of twoview.models.set_attention and of WeightNet's attention layers."""

from __future__ import annotations

import pytest
import torch

from twoview.errors import UsageError
from twoview.models import Packing, WeightNet
from twoview.models.set_attention import InducedSetAttention

pytestmark = pytest.mark.usefixtures("one_thread")


def _mask(lengths: list[int], n: int) -> torch.Tensor:
    return torch.arange(n)[None, :] < torch.tensor(lengths)[:, None]


def _active(layer: InducedSetAttention, seed: int = 0) -> InducedSetAttention:
    """The layer with a non-zero output projection (a fresh one is the identity)."""
    gen = torch.Generator().manual_seed(seed)
    with torch.no_grad():
        layer.out.weight.copy_(torch.randn(layer.out.weight.shape, generator=gen) * 0.3)
        layer.out.bias.copy_(torch.randn(layer.out.bias.shape, generator=gen) * 0.1)
    return layer


def _attention_net(seed: int = 0, **kwargs) -> WeightNet:
    torch.manual_seed(seed)
    net = WeightNet(6, (16, 16, 16), attention_after=[1], **kwargs).double()
    _active(net.attention["1"], seed)
    return net


class TestInducedSetAttention:
    def test_fresh_layer_is_the_identity(self):
        layer = InducedSetAttention(8, num_inducing=4, num_heads=2).double()
        x = torch.randn(7, 8, dtype=torch.float64)
        packing = Packing.from_mask(_mask([4, 3], 4))
        assert torch.equal(layer(x, packing), x)

    def test_rows_see_the_other_rows_of_their_pair_only(self):
        layer = _active(InducedSetAttention(8, num_inducing=4, num_heads=2).double())
        packing = Packing.from_mask(_mask([4, 3], 4))
        x = torch.randn(7, 8, dtype=torch.float64)
        y = layer(x, packing)
        x2 = x.clone()
        x2[2] += 1.0  # a row of pair 0
        y2 = layer(x2, packing)
        assert (y2[0] - y[0]).abs().max() > 1e-6  # global context within the pair
        torch.testing.assert_close(y2[4:], y[4:], rtol=0, atol=0)  # pair 1 untouched

    def test_permutation_equivariant(self):
        layer = _active(InducedSetAttention(8, num_inducing=4, num_heads=2).double())
        packing = Packing.from_mask(_mask([6], 6))
        x = torch.randn(6, 8, dtype=torch.float64)
        perm = torch.randperm(6)
        torch.testing.assert_close(layer(x[perm], packing), layer(x, packing)[perm])

    def test_gradcheck(self):
        layer = _active(InducedSetAttention(4, num_inducing=3, num_heads=2).double())
        packing = Packing.from_mask(_mask([3, 0, 2], 3))
        x = torch.randn(5, 4, dtype=torch.float64, requires_grad=True)
        assert torch.autograd.gradcheck(lambda t: layer(t, packing), (x,))

    def test_guards(self):
        with pytest.raises(UsageError, match="not divisible"):
            InducedSetAttention(6, num_heads=4)
        with pytest.raises(UsageError, match="must be >= 1"):
            InducedSetAttention(8, num_inducing=0)
        layer = InducedSetAttention(8)
        packing = Packing.from_mask(_mask([3], 3))
        with pytest.raises(ValueError, match="expected 8 channels"):
            layer(torch.zeros(3, 4), packing)
        with pytest.raises(ValueError, match="expected shape"):
            layer(torch.zeros(2, 8), packing)


class TestWeightNetAttention:
    def test_untrained_attention_leaves_the_net_unchanged(self):
        torch.manual_seed(0)
        plain = WeightNet(6, (16, 16)).double().eval()
        with_attention = WeightNet(6, (16, 16), attention_after=[0]).double().eval()
        missing, unexpected = with_attention.load_state_dict(plain.state_dict(), strict=False)
        assert not unexpected and all(k.startswith("attention.") for k in missing)
        x, mask = torch.randn(2, 9, 6, dtype=torch.float64), _mask([9, 5], 9)
        torch.testing.assert_close(with_attention(x, mask), plain(x, mask))

    @pytest.mark.parametrize("train", [True, False])
    def test_padding_and_empty_pairs(self, train: bool):
        net = _attention_net().train(train)
        mask = _mask([10, 4, 0], 10)
        x = torch.randn(3, 10, 6, dtype=torch.float64, requires_grad=True)
        w = net(x, mask)
        garbage = x.detach().clone()
        garbage[~mask] = 1e6
        torch.testing.assert_close(net(garbage, mask), w.detach())
        assert torch.all(w[~mask] == 0) and torch.isfinite(w).all()
        w.sum().backward()
        assert torch.isfinite(x.grad).all()
        assert all(torch.isfinite(p.grad).all() for p in net.parameters() if p.grad is not None)
        assert net.attention["1"].inducing.grad.abs().sum() > 0

    def test_folded_inference_equals_the_packed_path(self):
        net = _attention_net()
        net.train()
        for _ in range(3):  # move the running statistics off their initial values
            net(torch.randn(4, 12, 6, dtype=torch.float64), _mask([12, 7, 3, 12], 12))
        net.eval()
        x, mask = torch.randn(3, 12, 6, dtype=torch.float64), _mask([12, 8, 5], 12)
        packed = net.logits(x, mask)  # autograd on: the packed path
        with torch.no_grad():
            assert net._folded_inference()
            folded = net.logits(x, mask)
        torch.testing.assert_close(folded, packed.detach())

    def test_a_pair_does_not_depend_on_its_batch_in_eval(self):
        net = _attention_net().eval()
        x, mask = torch.randn(2, 8, 6, dtype=torch.float64), _mask([8, 6], 8)
        with torch.no_grad():
            both = net(x, mask)
            alone = net(x[1:, :6], mask[1:, :6])
        torch.testing.assert_close(alone[0], both[1, :6])

    def test_attention_after_out_of_range(self):
        with pytest.raises(UsageError, match=r"attention_after: .* in \[0, 1\]"):
            WeightNet(6, (8, 8), attention_after=[2])
