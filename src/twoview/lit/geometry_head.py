"""LightningModule that trains the learned-weight IHLS geometry head."""

from __future__ import annotations

from typing import Any

from hydra.utils import instantiate
from omegaconf import DictConfig
from torch import Tensor

from twoview.lit.common import PoseAUCLogging, optimizer_with_warmup, plain

MODEL_KEYS = ("x0", "x1", "tau", "mask", "K0", "K1")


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
        estimator: knobs of the deployed estimator that validation scores (see
            :class:`~twoview.lit.common.PoseAUCLogging`), e.g. ``{"schedule": ["ihls"]}``;
            None: ``conf/estimator/learned.yaml``'s defaults (``dfe`` / ``gradransac`` for
            those heads).
    """

    def __init__(
        self,
        model: dict | DictConfig,
        loss: dict | DictConfig,
        lr: float = 1e-3,
        weight_decay: float = 0.0,
        warmup_steps: int = 0,
        estimator: dict | DictConfig | None = None,
    ) -> None:
        super().__init__()
        self.save_hyperparameters({
            "model": plain(model), "loss": plain(loss), "lr": lr,
            "weight_decay": weight_decay, "warmup_steps": warmup_steps,
            "estimator": plain(estimator),
        })
        self.head = instantiate(self.hparams.model)
        self.loss = instantiate(self.hparams.loss)
        self._init_metrics()

    def forward(self, batch: dict[str, Any]) -> dict[str, Any]:
        return self.head(*(batch[k] for k in MODEL_KEYS), tau_schema=batch.get("tau_schema"))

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

    def _eval_step(self, batch: dict[str, Any], stage: str) -> None:
        _, out = self._shared_step(batch, stage)
        self._score(stage, batch, batch, out, batch.get("tau_schema"))

    def configure_optimizers(self) -> dict[str, Any]:
        return optimizer_with_warmup(self.parameters(), "adam", self.hparams.lr,
                                     self.hparams.weight_decay, self.hparams.warmup_steps)
