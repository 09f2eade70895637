"""Pieces shared by the LightningModules: plain hparams, optimizers, loaders, AUC logging."""

from __future__ import annotations

from collections.abc import Iterable
from typing import Any

import lightning as L
import torch
from omegaconf import DictConfig, OmegaConf
from torch import Tensor
from torch.utils.data import DataLoader, Dataset

from twoview.data import collate_pairs

OPTIMIZERS = ("adam", "adamw")


def plain(cfg: Any) -> Any:
    """DictConfig -> plain containers, so checkpoints hold only weights-only-safe types."""
    if isinstance(cfg, DictConfig):
        return OmegaConf.to_container(cfg, resolve=True)
    return cfg


def optimizer_with_warmup(
    params: Iterable[Tensor], name: str, lr: float, weight_decay: float, warmup_steps: int
) -> dict[str, Any]:
    """Adam / AdamW with a linear warm-up over ``warmup_steps`` optimizer steps (0: none)."""
    if name not in OPTIMIZERS:
        raise ValueError(f"optimizer must be one of {OPTIMIZERS}, got {name!r}")
    cls = torch.optim.Adam if name == "adam" else torch.optim.AdamW
    optimizer = cls(params, lr=lr, weight_decay=weight_decay)
    warmup = max(int(warmup_steps), 0)

    def factor(step: int) -> float:
        return 1.0 if warmup == 0 else min(1.0, (step + 1) / warmup)

    scheduler = torch.optim.lr_scheduler.LambdaLR(optimizer, factor)
    return {"optimizer": optimizer, "lr_scheduler": {"scheduler": scheduler, "interval": "step"}}


class SplitLoaders(L.LightningDataModule):
    """DataLoaders over ``self.datasets[split]`` (filled by ``setup``), collated by
    :func:`twoview.data.collate_pairs`; needs ``batch_size`` and ``num_workers`` hparams."""

    datasets: dict[str, Dataset]

    def _loader(self, name: str, shuffle: bool) -> DataLoader:
        if name not in self.datasets:
            raise RuntimeError(f"{type(self).__name__}: no '{name}' split configured")
        return DataLoader(
            self.datasets[name], batch_size=self.hparams.batch_size, shuffle=shuffle,
            num_workers=self.hparams.num_workers, collate_fn=collate_pairs,
            persistent_workers=self.hparams.num_workers > 0,
        )

    def train_dataloader(self) -> DataLoader:
        return self._loader("train", shuffle=True)

    def val_dataloader(self) -> DataLoader:
        return self._loader("val", shuffle=False)

    def test_dataloader(self) -> DataLoader:
        return self._loader("test", shuffle=False)


class PoseAUCLogging(L.LightningModule):
    """Logs ``{stage}/auc@{5,10,20}`` of ``self.val_auc`` / ``self.test_auc`` (PoseAUC, DDP
    deduplicated) at the end of each validation / test epoch, then resets them.

    Validation and test steps both run the subclass's ``_eval_step(batch, stage, metric)``,
    which updates ``metric`` (``self.val_auc`` or ``self.test_auc``).
    """

    def _eval_step(self, batch: dict[str, Any], stage: str, metric: Any) -> None:
        raise NotImplementedError(f"{type(self).__name__}: _eval_step is not implemented")

    def validation_step(self, batch: dict[str, Any], batch_idx: int) -> None:
        self._eval_step(batch, "val", self.val_auc)

    def test_step(self, batch: dict[str, Any], batch_idx: int) -> None:
        self._eval_step(batch, "test", self.test_auc)

    def _log_auc(self, stage: str, metric: Any) -> None:
        for key, value in metric.compute().items():
            self.log(f"{stage}/{key}", value.double(), prog_bar=key == "auc@5", sync_dist=False,
                     rank_zero_only=False)
        metric.reset()

    def on_validation_epoch_end(self) -> None:
        if self.val_auc.update_count:
            self._log_auc("val", self.val_auc)

    def on_test_epoch_end(self) -> None:
        if self.test_auc.update_count:
            self._log_auc("test", self.test_auc)
