"""Pieces shared by the LightningModules: plain hparams, optimizers, match precision."""

from __future__ import annotations

from collections.abc import Iterable
from typing import Any

import lightning as L
import torch
from omegaconf import DictConfig, OmegaConf
from torch import Tensor
from torch.utils.data import DataLoader, Dataset

from twoview.data import collate_pairs
from twoview.geometry import (
    essential_from_fundamental,
    normalize_keypoints,
    relative_pose_error,
    skew,
    symmetric_epipolar_distance,
    weighted_pose_from_essential,
)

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


@torch.no_grad()
def final_pose_errors(
    out: dict[str, Any], matches: dict[str, Any], batch: dict[str, Any], inlier_threshold: float,
    min_matches: int = 0, polish_iterations: int = 0, polish_kernel_px: float | None = 1.0,
) -> tuple[Tensor, Tensor]:
    """(err_R, err_t) in degrees of a head's final estimate F_M, each (B,); inf on failure.

    The pose is :func:`twoview.geometry.weighted_pose_from_essential` of E = K1^T F_M K0 with
    the final weights (the learned estimator's final stage): valid matches whose weight
    exceeds ``inlier_threshold`` vote in the cheirality check, then the optional Sampson
    polish. A non-finite F, or fewer than ``min_matches`` valid matches, is a failure.

    Args:
        out: the head's output (``F`` and ``weights`` lists).
        matches: ``x0``, ``x1`` (B, N, 2) and ``mask`` (B, N) the head ran on.
        batch: ``K0``, ``K1`` (B, 3, 3) and ``T_0to1`` (B, 4, 4).
        inlier_threshold: weight threshold of the vote.
        min_matches: fewer valid matches than this count as a failure.
        polish_iterations, polish_kernel_px: the pose polish (0 iterations: none).
    """
    f64 = torch.float64
    F, mask = out["F"][-1].detach().to(f64), matches["mask"]
    finite = torch.isfinite(F).flatten(1).all(-1)
    F = torch.where(finite[:, None, None], F, torch.eye(3, dtype=f64, device=F.device))
    K0, K1 = batch["K0"].to(f64), batch["K1"].to(f64)
    R, t = weighted_pose_from_essential(
        essential_from_fundamental(F, K0, K1), matches["x0"], matches["x1"], K0, K1,
        out["weights"][-1].detach(), mask, vote_threshold=inlier_threshold,
        polish_iterations=polish_iterations, polish_kernel_px=polish_kernel_px)
    T = batch["T_0to1"].double()
    err_R, err_t = relative_pose_error(R, t, T[:, :3, :3], T[:, :3, 3])
    bad = ~finite | (mask.sum(-1) < min_matches)
    inf = torch.full_like(err_R, float("inf"))
    return torch.where(bad, inf, err_R), torch.where(bad, inf, err_t)


@torch.no_grad()
def epipolar_errors(x0: Tensor, x1: Tensor, batch: dict[str, Any]) -> Tensor:
    """LoFTR's match error: squared symmetric epipolar distance of K-normalised points to E_gt.

    Args:
        x0, x1: (B, N, 2) pixel matches.
        batch: with ``K0``, ``K1`` (B, 3, 3) and ``T_0to1`` (B, 4, 4).

    Returns:
        (B, N) float64 errors (compare with LoFTR's 5e-4 ScanNet / 1e-4 MegaDepth threshold).
    """
    f64 = torch.float64
    T = batch["T_0to1"].to(x0.device, f64)
    E = skew(T[:, :3, 3]) @ T[:, :3, :3]
    n0 = normalize_keypoints(x0.to(f64), batch["K0"].to(x0.device, f64))
    n1 = normalize_keypoints(x1.to(f64), batch["K1"].to(x0.device, f64))
    return symmetric_epipolar_distance(n0, n1, E, squared=True)


def match_precision(x0: Tensor, x1: Tensor, mask: Tensor, batch: dict[str, Any],
                    threshold: float) -> tuple[Tensor, Tensor]:
    """Per-pair precision (fraction of matches with epipolar error < threshold) and count.

    Args:
        x0, x1: (B, N, 2) pixel matches; mask: (B, N) bool valid entries.
        batch: see :func:`epipolar_errors`.
        threshold: error threshold on the squared normalised symmetric epipolar distance.

    Returns:
        precision (B,) float64 (0 for a pair without matches) and counts (B,) int64.
    """
    err = epipolar_errors(x0, x1, batch)
    good = (err < threshold) & mask
    counts = mask.sum(-1)
    precision = good.sum(-1).double() / counts.clamp_min(1).double()
    return precision, counts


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
    deduplicated) at the end of each validation / test epoch, then resets them."""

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
