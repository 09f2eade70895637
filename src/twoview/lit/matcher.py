"""LightningModule that trains the LoFTR matcher with its coarse and fine losses."""

from __future__ import annotations

from typing import Any

import lightning as L
from hydra.utils import instantiate
from omegaconf import DictConfig
from torch import Tensor

from twoview.lit.common import optimizer_with_warmup, plain
from twoview.metrics import match_precision
from twoview.models.matchers.loftr_supervision import coarse_supervision


class MatcherModule(L.LightningModule):
    """LoFTR from scratch (``stage=matcher``): L_match = coarse focal + fine l2-with-std.

    Logged: ``train/loss`` and ``val/loss`` with their ``loss_c`` / ``loss_f`` parts, the
    ``coarse_precision`` of the predicted coarse cells against the depth ground truth, and at
    validation the inference matches' ``val/precision`` (LoFTR's metric: squared symmetric
    epipolar distance of K-normalised matches to E_gt below ``epipolar_threshold``) and
    ``val/num_matches``.

    Args:
        matcher: config of a :class:`twoview.models.matchers.LoFTRMatcher`.
        loss: config of a :class:`twoview.models.matchers.LoFTRLoss`.
        lr: learning rate (LoFTR: AdamW 6e-3 at a total batch of 64, scaled linearly).
        optimizer: ``"adamw"`` (LoFTR) or ``"adam"``.
        weight_decay: weight decay (LoFTR: 0.1).
        warmup_steps: linear warm-up length in optimizer steps.
        epipolar_threshold: precision threshold (5e-4 ScanNet, 1e-4 MegaDepth in LoFTR).
        depth_tol: relative depth-consistency tolerance of the coarse supervision.
    """

    def __init__(
        self,
        matcher: dict | DictConfig,
        loss: dict | DictConfig,
        lr: float = 6e-3,
        optimizer: str = "adamw",
        weight_decay: float = 0.1,
        warmup_steps: int = 0,
        epipolar_threshold: float = 5e-4,
        depth_tol: float = 0.2,
    ) -> None:
        super().__init__()
        self.save_hyperparameters({
            "matcher": plain(matcher), "loss": plain(loss), "lr": lr, "optimizer": optimizer,
            "weight_decay": weight_decay, "warmup_steps": warmup_steps,
            "epipolar_threshold": epipolar_threshold, "depth_tol": depth_tol,
        })
        self.matcher = instantiate(self.hparams.matcher)
        # the matcher is built in inference mode; Lightning keeps a module's mode at fit start
        self.matcher.train()
        self.loss = instantiate(self.hparams.loss)

    def _loss(self, batch: dict[str, Any], stage: str) -> Tensor:
        spv = coarse_supervision(batch, depth_tol=self.hparams.depth_tol)
        out = self.matcher.forward_train(batch, spv)
        total, logs = self.loss(out, spv)
        size = batch["image0"].shape[0]
        sync = stage != "train"
        self.log(f"{stage}/loss", total, prog_bar=True, batch_size=size, sync_dist=sync)
        for key, value in logs.items():
            self.log(f"{stage}/{key}", value, batch_size=size, sync_dist=sync)
        return total

    def training_step(self, batch: dict[str, Any], batch_idx: int) -> Tensor:
        return self._loss(batch, "train")

    def validation_step(self, batch: dict[str, Any], batch_idx: int) -> None:
        self._loss(batch, "val")
        matches = self.matcher(batch["image0"], batch["image1"], batch.get("mask0"),
                               batch.get("mask1"))
        padded = matches.padded()
        dev = batch["K0"].device
        precision, counts = match_precision(padded["x0"].to(dev), padded["x1"].to(dev),
                                            padded["mask"].to(dev), batch,
                                            self.hparams.epipolar_threshold)
        size = batch["image0"].shape[0]
        self.log("val/precision", precision.mean(), prog_bar=True, batch_size=size,
                 sync_dist=True)
        self.log("val/num_matches", counts.double().mean(), batch_size=size, sync_dist=True)

    def configure_optimizers(self) -> dict[str, Any]:
        return optimizer_with_warmup(self.parameters(), self.hparams.optimizer, self.hparams.lr,
                                     self.hparams.weight_decay, self.hparams.warmup_steps)
