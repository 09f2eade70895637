"""CachedPairs: the synthetic pairs are generated once and the batches do not change."""

from __future__ import annotations

import torch

from twoview.data import SyntheticTwoView
from twoview.lit import SyntheticDataModule
from twoview.lit.datamodule import CachedPairs


class _Counting(SyntheticTwoView):
    calls = 0

    def generate(self, index: int):  # noqa: ANN201
        type(self).calls += 1
        return super().generate(index)


def test_cached_items_equal_fresh_ones_and_are_generated_once() -> None:
    ds = _Counting("val", seed=3, num_pairs=4, num_matches=(32, 48))
    cached = CachedPairs(ds)
    first = [cached[i] for i in range(4)]
    again = [cached[i] for i in range(4)]
    assert _Counting.calls == 4 and len(cached) == 4
    fresh = SyntheticTwoView("val", seed=3, num_pairs=4, num_matches=(32, 48))
    for i in range(4):
        assert again[i] is first[i]
        for key, value in fresh[i].items():
            if isinstance(value, torch.Tensor):
                assert torch.equal(first[i][key], value), key


def _module(cache: bool) -> SyntheticDataModule:
    dm = SyntheticDataModule(
        train={"split": "train", "num_pairs": 6, "num_matches": [32, 48], "max_matches": 48},
        val={"split": "val", "num_pairs": 2, "num_matches": [32, 48], "max_matches": 48},
        batch_size=3, cache=cache)
    dm.setup("fit")
    return dm


def test_cached_loader_gives_the_same_batches() -> None:
    cached, fresh = _module(True), _module(False)
    assert isinstance(cached.datasets["train"], CachedPairs)
    assert isinstance(fresh.datasets["train"], SyntheticTwoView)
    for epoch in range(2):
        torch.manual_seed(epoch)
        a_batches = list(cached.train_dataloader())
        torch.manual_seed(epoch)
        b_batches = list(fresh.train_dataloader())
        assert len(a_batches) == len(b_batches) == 2
        for a, b in zip(a_batches, b_batches, strict=True):
            assert a["pair_id"] == b["pair_id"]
            assert torch.equal(a["x0"], b["x0"]) and torch.equal(a["tau"], b["tau"])
            a["x0"].zero_()  # collated batches are copies: the cache must not change
