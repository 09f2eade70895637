"""Pieces shared by the LightningModules: plain hparams, optimizers, loaders, AUC logging."""

from __future__ import annotations

from collections.abc import Iterable
from typing import Any

import lightning as L
import torch
from omegaconf import DictConfig, OmegaConf
from torch import Tensor, nn
from torch.utils.data import DataLoader, Dataset

from twoview.data import collate_pairs
from twoview.errors import UsageError
from twoview.estimators import Estimator, build
from twoview.estimators.heads import pose_of_estimate
from twoview.evaluation import pair_errors
from twoview.geometry import relative_pose_error
from twoview.metrics import PoseAUC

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
        raise UsageError(f"optimizer must be one of {OPTIMIZERS}, got {name!r}")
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

    def _loader(self, name: str, shuffle: bool, dataset: Dataset | None = None) -> DataLoader:
        """The loader of split ``name`` (or of ``dataset``, a part of it)."""
        if dataset is None:
            if name not in self.datasets:
                raise RuntimeError(f"{type(self).__name__}: no '{name}' split configured")
            dataset = self.datasets[name]
        return DataLoader(
            dataset, batch_size=self.hparams.batch_size, shuffle=shuffle,
            num_workers=self.hparams.num_workers, collate_fn=collate_pairs,
            persistent_workers=self.hparams.num_workers > 0,
        )

    def train_dataloader(self) -> DataLoader:
        return self._loader("train", shuffle=True)

    def val_dataloader(self) -> DataLoader:
        return self._loader("val", shuffle=False)

    def test_dataloader(self) -> DataLoader:
        return self._loader("test", shuffle=False)


DEPLOYED_ESTIMATOR = {"GeometryHead": "learned", "DFEHead": "dfe",
                      "GradRansacHead": "gradransac"}
"""Head class name -> the estimator that ships it (what validation scores)."""


class PoseAUCLogging(L.LightningModule):
    """Validation and test of a head: two pose AUCs per stage, DDP-deduplicated.

    * ``{stage}/auc@{5,10,20}``: the deployed pipeline, the same estimator (and code) as
      ``eval.py estimator=learned`` (``dfe``, ``gradransac`` for those heads) with the
      module's ``estimator`` knobs. The checkpoint monitor reads ``val/auc@5``.
    * ``{stage}/head_auc@{5,10,20}``: the training-time pipeline, the pose of the head's
      final F_M by the weighted cheirality vote (no polish).

    Subclasses set ``self.head`` and ``hparams.estimator`` (a dict of estimator knobs, an
    optional ``name``; None: the defaults), and their ``_eval_step(batch, stage)`` calls
    :meth:`_score`.
    """

    def _init_metrics(self) -> None:
        self.auc = nn.ModuleDict({f"{stage}{kind}": PoseAUC() for stage in ("val", "test")
                                  for kind in ("", "_head")})
        self._deployed: Estimator | None = None

    def deployed_estimator(self) -> Estimator:
        """The estimator that validation scores, built once around ``self.head``."""
        if self._deployed is None:
            knobs = dict(self.hparams.get("estimator") or {})
            name = knobs.pop("name", None) or DEPLOYED_ESTIMATOR.get(type(self.head).__name__)
            if name is None:
                raise UsageError(f"no deployed estimator known for a {type(self.head).__name__}"
                                 "; set the module's estimator.name")
            self._deployed = build(name, head=self.head, **knobs)
        return self._deployed

    def _eval_step(self, batch: dict[str, Any], stage: str) -> None:
        raise NotImplementedError(f"{type(self).__name__}: _eval_step is not implemented")

    def _score(self, stage: str, batch: dict[str, Any], matches: dict[str, Any],
               out: dict[str, Any], tau_schema: Any) -> None:
        """Update both AUCs of ``stage`` from the head output ``out`` on ``matches``
        (``x0``, ``x1``, ``tau``, ``mask``) and the batch's ``K0``, ``K1``, ``T_0to1``."""
        ids = list(batch["pair_id"])
        T = batch["T_0to1"].double()
        vote = getattr(self.deployed_estimator(), "inlier_threshold", 0.5)
        R, t, finite = pose_of_estimate(out["F"][-1].detach(), out["weights"][-1].detach(),
                                        matches["x0"].detach(), matches["x1"].detach(),
                                        matches["mask"].bool(), batch["K0"], batch["K1"], vote)
        err_R, err_t = relative_pose_error(R, t, T[:, :3, :3], T[:, :3, 3])
        inf = torch.full_like(err_R, float("inf"))
        self.auc[f"{stage}_head"].update(torch.where(finite, err_R, inf),
                                         torch.where(finite, err_t, inf), ids)
        results = self.deployed_estimator().estimate_batch({
            "x0": matches["x0"].detach(), "x1": matches["x1"].detach(),
            "tau": matches["tau"].detach(), "mask": matches["mask"],
            "K0": batch["K0"], "K1": batch["K1"], "tau_schema": tau_schema})
        errs = [pair_errors(res, T[i].cpu()) for i, res in enumerate(results)]
        dev = err_R.device
        self.auc[stage].update(torch.tensor([e[0] for e in errs], dtype=torch.float64, device=dev),
                               torch.tensor([e[1] for e in errs], dtype=torch.float64, device=dev),
                               ids)

    def validation_step(self, batch: dict[str, Any], batch_idx: int) -> None:
        self._eval_step(batch, "val")

    def test_step(self, batch: dict[str, Any], batch_idx: int) -> None:
        self._eval_step(batch, "test")

    def _log_auc(self, stage: str) -> None:
        for suffix, prefix in (("", ""), ("_head", "head_")):
            metric = self.auc[stage + suffix]
            if not metric.update_count:
                continue
            for key, value in metric.compute().items():
                self.log(f"{stage}/{prefix}{key}", value.double(),
                         prog_bar=key == "auc@5" and not prefix, sync_dist=False,
                         rank_zero_only=False)
            metric.reset()

    def on_validation_epoch_end(self) -> None:
        self._log_auc("val")

    def on_test_epoch_end(self) -> None:
        self._log_auc("test")
