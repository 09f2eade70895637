"""LightningDataModule over the synthetic two-view splits."""

from __future__ import annotations

from typing import Any

from omegaconf import DictConfig, OmegaConf

from twoview.data import SyntheticTwoView
from twoview.lit.common import SplitLoaders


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
    """

    def __init__(
        self,
        train: dict | DictConfig,
        val: dict | DictConfig,
        test: dict | DictConfig | None = None,
        batch_size: int = 16,
        num_workers: int = 0,
        seed: int = 0,
    ) -> None:
        super().__init__()
        self.split_kwargs = {"train": _kwargs(train), "val": _kwargs(val),
                             "test": _kwargs(test) if test is not None else None}
        # plain containers only, so checkpoints load with torch.load(weights_only=True)
        self.save_hyperparameters({**self.split_kwargs, "batch_size": batch_size,
                                   "num_workers": num_workers, "seed": seed}, logger=False)
        self.datasets: dict[str, SyntheticTwoView] = {}

    def setup(self, stage: str | None = None) -> None:
        for name, kwargs in self.split_kwargs.items():
            if kwargs is not None and name not in self.datasets:
                self.datasets[name] = SyntheticTwoView(seed=self.hparams.seed, **kwargs)
