"""LightningModule that trains the learned-weight IHLS geometry head."""

from __future__ import annotations

from typing import Any

import torch
from hydra.utils import instantiate
from omegaconf import DictConfig, OmegaConf
from torch import Tensor

from twoview.geometry import pose_from_fundamental, relative_pose_error
from twoview.lit.common import PoseAUCLogging
from twoview.metrics import PoseAUC

MODEL_KEYS = ("x0", "x1", "tau", "mask", "K0", "K1")


def _plain(cfg: Any) -> Any:
    """DictConfig -> plain containers, so checkpoints hold only weights-only-safe types."""
    if isinstance(cfg, DictConfig):
        return OmegaConf.to_container(cfg, resolve=True)
    return cfg


class GeometryHeadModule(PoseAUCLogging):
    """Geometry head + L_twg, Adam with optional linear warm-up.

    The head and the loss are given as Hydra configs (``_target_`` dicts) and built here,
    so ``save_hyperparameters`` stores plain data and ``load_from_checkpoint`` rebuilds the
    exact model.

    Args:
        model: config of a :class:`twoview.models.GeometryHead`.
        loss: config of a :class:`twoview.losses.TwoViewLoss`.
        lr: Adam learning rate.
        weight_decay: Adam weight decay.
        warmup_steps: linear learning-rate warm-up length in optimizer steps (0 = off).
        inlier_threshold: final weights above this vote in the cheirality check at eval.
    """

    def __init__(
        self,
        model: dict | DictConfig,
        loss: dict | DictConfig,
        lr: float = 1e-4,
        weight_decay: float = 0.0,
        warmup_steps: int = 0,
        inlier_threshold: float = 0.5,
    ) -> None:
        super().__init__()
        self.save_hyperparameters({
            "model": _plain(model), "loss": _plain(loss), "lr": lr,
            "weight_decay": weight_decay, "warmup_steps": warmup_steps,
            "inlier_threshold": inlier_threshold,
        })
        self.head = instantiate(self.hparams.model)
        self.loss = instantiate(self.hparams.loss)
        self.val_auc = PoseAUC()
        self.test_auc = PoseAUC()

    def forward(self, batch: dict[str, Any]) -> dict[str, Any]:
        return self.head(*(batch[k] for k in MODEL_KEYS))

    def _shared_step(self, batch: dict[str, Any], stage: str) -> tuple[Tensor, dict[str, Any]]:
        out = self(batch)
        total, logs = self.loss(out["F"], batch, valid=out["converged"], weights=out["weights"])
        size = batch["x0"].shape[0]
        sync = stage != "train"
        self.log(f"{stage}/loss", total, prog_bar=True, batch_size=size, sync_dist=sync)
        for key, value in logs.items():
            self.log(f"{stage}/{key}", value, batch_size=size, sync_dist=sync)
        self.log(f"{stage}/solver_iters", out["iterations"].double().mean(), batch_size=size,
                 sync_dist=sync)
        return total, out

    def training_step(self, batch: dict[str, Any], batch_idx: int) -> Tensor:
        total, _ = self._shared_step(batch, "train")
        return total

    @torch.no_grad()
    def pose_errors(self, batch: dict[str, Any], out: dict[str, Any]) -> tuple[Tensor, Tensor]:
        """(err_R, err_t) in degrees of the final estimate, each (B,); inf on failure."""
        F = out["F"][-1]
        vote = batch["mask"] & (out["weights"][-1] > self.hparams.inlier_threshold)
        vote = torch.where(vote.sum(-1, keepdim=True) >= 5, vote, batch["mask"])
        R, t = pose_from_fundamental(F, batch["K0"], batch["K1"], batch["x0"], batch["x1"], vote)
        T = batch["T_0to1"]
        err_R, err_t = relative_pose_error(R.double(), t.double(), T[:, :3, :3].double(),
                                           T[:, :3, 3].double())
        bad = ~torch.isfinite(F).all(-1).all(-1)
        inf = torch.full_like(err_R, float("inf"))
        return torch.where(bad, inf, err_R), torch.where(bad, inf, err_t)

    def _eval_step(self, batch: dict[str, Any], stage: str, metric: PoseAUC) -> None:
        _, out = self._shared_step(batch, stage)
        err_R, err_t = self.pose_errors(batch, out)
        metric.update(err_R, err_t, list(batch["pair_id"]))

    def validation_step(self, batch: dict[str, Any], batch_idx: int) -> None:
        self._eval_step(batch, "val", self.val_auc)

    def test_step(self, batch: dict[str, Any], batch_idx: int) -> None:
        self._eval_step(batch, "test", self.test_auc)

    def configure_optimizers(self) -> dict[str, Any]:
        optimizer = torch.optim.Adam(self.parameters(), lr=self.hparams.lr,
                                     weight_decay=self.hparams.weight_decay)
        warmup = max(int(self.hparams.warmup_steps), 0)

        def factor(step: int) -> float:
            return 1.0 if warmup == 0 else min(1.0, (step + 1) / warmup)

        scheduler = torch.optim.lr_scheduler.LambdaLR(optimizer, factor)
        return {"optimizer": optimizer,
                "lr_scheduler": {"scheduler": scheduler, "interval": "step"}}
