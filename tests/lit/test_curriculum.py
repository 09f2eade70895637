"""The outlier-ratio curriculum of MatchCacheDataModule (``curriculum_epochs``)."""

from __future__ import annotations

from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest

from twoview.data import MatchCacheDataset
from twoview.errors import UsageError
from twoview.lit import MatchCacheDataModule


def _module(root: Path, curriculum_epochs: int) -> MatchCacheDataModule:
    dm = MatchCacheDataModule(str(root), {"split": "train"}, {"split": "val"},
                              max_matches=16, batch_size=1,
                              curriculum_epochs=curriculum_epochs)
    dm.setup("fit")
    return dm


def test_outlier_ratios_are_the_items(stub_match_cache: Path) -> None:
    ds = MatchCacheDataset(stub_match_cache / "train", max_matches=16)
    ratios = ds.outlier_ratios()
    assert ratios.shape == (len(ds),)
    np.testing.assert_allclose(ratios, [ds[i]["outlier_ratio"] for i in range(len(ds))])
    assert len(set(ratios.round(6))) > 1  # the ordering below is not trivial


def test_epochs_draw_nested_easiest_first_subsets(stub_match_cache: Path) -> None:
    dm = _module(stub_match_cache, curriculum_epochs=2)
    ratios = dm.datasets["train"].outlier_ratios()
    first, second, rest = (set(dm.curriculum_pairs(e).tolist()) for e in (0, 1, 2))
    assert first and first <= second <= rest == set(range(len(ratios)))
    assert len(first) < len(rest)
    outside = sorted(set(range(len(ratios))) - first)
    assert ratios[sorted(first)].max() <= ratios[outside].min()


def test_the_loader_draws_the_epochs_pairs(stub_match_cache: Path) -> None:
    dm = _module(stub_match_cache, curriculum_epochs=2)
    dm.trainer = SimpleNamespace(reload_dataloaders_every_n_epochs=1, current_epoch=0)
    ids = {b["pair_id"][0] for b in dm.train_dataloader()}
    train = dm.datasets["train"]
    assert ids == {train[i]["pair_id"] for i in dm.curriculum_pairs(0)}
    dm.trainer.current_epoch = 5
    assert len(list(dm.train_dataloader())) == len(train)


def test_needs_reloading_loaders_every_epoch(stub_match_cache: Path) -> None:
    dm = _module(stub_match_cache, curriculum_epochs=1)
    dm.trainer = SimpleNamespace(reload_dataloaders_every_n_epochs=0, current_epoch=0)
    with pytest.raises(UsageError, match="reload_dataloaders_every_n_epochs=1"):
        dm.train_dataloader()
    with pytest.raises(UsageError, match="curriculum_epochs: must be >= 0"):
        MatchCacheDataModule(str(stub_match_cache), {}, {}, curriculum_epochs=-1)


def test_off_by_default(stub_match_cache: Path) -> None:
    dm = _module(stub_match_cache, curriculum_epochs=0)
    assert len(list(dm.train_dataloader())) == len(dm.datasets["train"])
