"""LightningDataModules over the synthetic two-view splits and over a built match cache."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
from omegaconf import DictConfig, OmegaConf
from torch.utils.data import DataLoader, Dataset, Subset

from twoview.data import MatchCacheDataset, SyntheticTwoView
from twoview.errors import UsageError
from twoview.lit.common import SplitLoaders


class CachedPairs(Dataset):
    """Keeps every item of a deterministic dataset after its first access.

    Synthetic pairs are pure functions of (seed, index), so caching changes nothing but the
    time: from the second epoch on no pair is generated again (about 1.5 ms per pair, a
    few per cent of a CPU training step). The cache lives in each DataLoader process;
    items are shared, so the collate function must copy (``collate_pairs`` stacks).

    Args:
        dataset: any map-style dataset with deterministic items.
    """

    def __init__(self, dataset: Dataset) -> None:
        self.dataset = dataset
        self._items: dict[int, Any] = {}

    def __len__(self) -> int:
        return len(self.dataset)  # type: ignore[arg-type]

    def __getitem__(self, index: int) -> Any:
        index = int(index)
        if index not in self._items:
            self._items[index] = self.dataset[index]
        return self._items[index]


def _kwargs(cfg: dict | DictConfig | None) -> dict[str, Any]:
    if cfg is None:
        return {}
    if isinstance(cfg, DictConfig):
        return OmegaConf.to_container(cfg, resolve=True)
    return dict(cfg)


class SyntheticDataModule(SplitLoaders):
    """Train / val / test loaders of :class:`SyntheticTwoView` splits.

    Every pair is a pure function of (seed, index), so all DDP ranks and workers agree;
    Lightning adds the DistributedSampler under DDP.

    Args:
        train, val, test: keyword arguments of ``SyntheticTwoView`` (``split``,
            ``num_pairs`` and any preset override); ``test`` may be None.
        batch_size: pairs per device and step.
        num_workers: DataLoader workers.
        seed: dataset seed shared by all splits.
        cache: keep the generated pairs in memory across epochs (:class:`CachedPairs`;
            about 20 kB per pair of 512 matches).
    """

    def __init__(
        self,
        train: dict | DictConfig,
        val: dict | DictConfig,
        test: dict | DictConfig | None = None,
        batch_size: int = 16,
        num_workers: int = 0,
        seed: int = 0,
        cache: bool = True,
    ) -> None:
        super().__init__()
        self.split_kwargs = {"train": _kwargs(train), "val": _kwargs(val),
                             "test": _kwargs(test) if test is not None else None}
        # plain containers only, so checkpoints load with torch.load(weights_only=True)
        self.save_hyperparameters({**self.split_kwargs, "batch_size": batch_size,
                                   "num_workers": num_workers, "seed": seed, "cache": cache},
                                  logger=False)
        self.datasets: dict[str, Dataset] = {}

    def setup(self, stage: str | None = None) -> None:
        for name, kwargs in self.split_kwargs.items():
            if kwargs is not None and name not in self.datasets:
                dataset = SyntheticTwoView(seed=self.hparams.seed, **kwargs)
                self.datasets[name] = CachedPairs(dataset) if self.hparams.cache else dataset


class MatchCacheDataModule(SplitLoaders):
    """Train / val / test loaders of a built match cache (:class:`MatchCacheDataset`).

    The cache's splits are folders ``<match_cache_dir>/<split>`` (built by
    ``scripts/build_match_cache.py``); their items have the synthetic keys, so the
    geometry-head modules train on a real matcher's matches as on synthetic ones.

    Args:
        match_cache_dir: folder holding the split folders (``~`` expanded).
        train, val, test: ``{"split": folder name, "num_pairs": first pairs or None}``;
            ``test`` may be None.
        max_matches: padded length M (a pair with more keeps its M most confident).
        batch_size: pairs per device and step.
        num_workers: DataLoader workers.
        curriculum_epochs: a curriculum on the outlier ratio (0: off). In epoch
            e < ``curriculum_epochs`` the train loader draws only the train pairs whose
            outlier ratio is at most its (e + 1) / (curriculum_epochs + 1) quantile, easiest
            first; from epoch ``curriculum_epochs`` on, all of them. Needs the trainer's
            ``reload_dataloaders_every_n_epochs=1``.

    Raises:
        FileNotFoundError: a split folder holds no cache (names the builder command).
        ValueError: the splits' tau schemas differ.
    """

    def __init__(
        self,
        match_cache_dir: str,
        train: dict | DictConfig,
        val: dict | DictConfig,
        test: dict | DictConfig | None = None,
        max_matches: int = 2048,
        batch_size: int = 8,
        num_workers: int = 0,
        curriculum_epochs: int = 0,
    ) -> None:
        super().__init__()
        if int(curriculum_epochs) < 0:
            raise UsageError(f"curriculum_epochs: must be >= 0, got {curriculum_epochs}")
        self.split_kwargs = {"train": _kwargs(train), "val": _kwargs(val),
                             "test": _kwargs(test) if test is not None else None}
        self.save_hyperparameters({"match_cache_dir": str(match_cache_dir),
                                   **self.split_kwargs, "max_matches": max_matches,
                                   "batch_size": batch_size, "num_workers": num_workers,
                                   "curriculum_epochs": int(curriculum_epochs)},
                                  logger=False)
        self.datasets: dict[str, Dataset] = {}
        self._train_ratios: np.ndarray | None = None

    def setup(self, stage: str | None = None) -> None:
        root = Path(self.hparams.match_cache_dir).expanduser()
        for name, kwargs in self.split_kwargs.items():
            if kwargs is not None and name not in self.datasets:
                self.datasets[name] = MatchCacheDataset(
                    root / str(kwargs.get("split", name)), max_matches=self.hparams.max_matches,
                    num_pairs=kwargs.get("num_pairs"), name=f"rendered_lg_{name}")
        schemas = {ds.tau_schema for ds in self.datasets.values()}
        if len(schemas) > 1:
            raise ValueError(f"match cache splits under {root} have different tau schemas: "
                             f"{sorted(schemas)}")

    def curriculum_pairs(self, epoch: int) -> np.ndarray:
        """Indices of the train pairs that epoch ``epoch`` draws (see ``curriculum_epochs``)."""
        train = self.datasets["train"]
        stages = self.hparams.curriculum_epochs
        if epoch >= stages:
            return np.arange(len(train))
        if self._train_ratios is None:
            self._train_ratios = train.outlier_ratios()
        cut = np.quantile(self._train_ratios, (epoch + 1) / (stages + 1))
        return np.flatnonzero(self._train_ratios <= cut)

    def train_dataloader(self) -> DataLoader:
        if self.hparams.curriculum_epochs == 0:
            return super().train_dataloader()
        trainer = self.trainer
        if trainer is None or trainer.reload_dataloaders_every_n_epochs != 1:
            raise UsageError("data.curriculum_epochs > 0 needs "
                             "trainer.reload_dataloaders_every_n_epochs=1")
        pairs = self.curriculum_pairs(trainer.current_epoch).tolist()
        return self._loader("train", shuffle=True, dataset=Subset(self.datasets["train"], pairs))
