"""LightningModule for the full pipeline: LoFTR matches -> geometry head, trained jointly."""

from __future__ import annotations

from typing import Any

import torch
from hydra.utils import instantiate
from omegaconf import DictConfig
from torch import Tensor

from twoview.estimators.checkpoints import head_state_dict
from twoview.lit.common import PoseAUCLogging, optimizer_with_warmup, plain
from twoview.metrics import match_precision
from twoview.models.matchers.base import Matches, pad_matches
from twoview.models.matchers.loftr_supervision import coarse_supervision

MIN_MATCHES = 8


class EndToEndModule(PoseAUCLogging):
    """Matcher + geometry head: L = mean_m L_twg(F_m) + lambda * L_match.

    ``freeze_matcher=True`` is ``stage=head``: the matcher runs in inference mode without
    gradients and only the head trains (L_match is not computed). Otherwise
    (``stage=end2end``) the predicted coarse matches of LoFTR's training forward (the GT
    padding removed) feed the head with their differentiable fine keypoints and tau, and
    the matcher gets both the pose gradient and lambda * L_match.

    Logged: ``train/loss``, the L_twg parts, ``loss_match`` parts, ``val/auc@{5,10,20}``
    (PoseAUC, DDP-deduplicated), ``val/precision`` and ``val/num_matches``, the mean solver
    iterations and the fraction of pairs converged.

    Args:
        matcher: config of a :class:`twoview.models.matchers.LoFTRMatcher`.
        model: config of a :class:`twoview.models.GeometryHead`.
        loss: config of a :class:`twoview.losses.TwoViewLoss`.
        match_loss: config of a :class:`twoview.models.matchers.LoFTRLoss`.
        lambda_match: lambda (paper: 1).
        freeze_matcher: train the head only.
        lr: Adam learning rate (paper: 1e-4 head, 1e-5 end-to-end).
        weight_decay: Adam weight decay.
        warmup_steps: linear warm-up length in optimizer steps.
        max_matches: cap on the matches per pair fed to the head.
        epipolar_threshold: match-precision threshold (see MatcherModule).
        matcher_weights: optional checkpoint loaded into the matcher at construction (an
            official LoFTR checkpoint or a MatcherModule checkpoint).
        head_weights: optional GeometryHeadModule / EndToEndModule checkpoint whose
            ``head.*`` weights initialise the head (stage 3 starts from stage 2).
        depth_tol: relative depth-consistency tolerance of the coarse supervision.
        estimator: knobs of the deployed estimator that validation scores on the matches
            (see :class:`~twoview.lit.common.PoseAUCLogging`); None: its defaults.
    """

    def __init__(
        self,
        matcher: dict | DictConfig,
        model: dict | DictConfig,
        loss: dict | DictConfig,
        match_loss: dict | DictConfig,
        lambda_match: float = 1.0,
        freeze_matcher: bool = False,
        lr: float = 1e-5,
        weight_decay: float = 0.0,
        warmup_steps: int = 0,
        max_matches: int = 2048,
        epipolar_threshold: float = 5e-4,
        matcher_weights: str | None = None,
        head_weights: str | None = None,
        depth_tol: float = 0.2,
        estimator: dict | DictConfig | None = None,
    ) -> None:
        super().__init__()
        self.save_hyperparameters({
            "matcher": plain(matcher), "model": plain(model), "loss": plain(loss),
            "match_loss": plain(match_loss), "lambda_match": lambda_match,
            "freeze_matcher": freeze_matcher, "lr": lr, "weight_decay": weight_decay,
            "warmup_steps": warmup_steps, "max_matches": max_matches,
            "epipolar_threshold": epipolar_threshold,
            "matcher_weights": matcher_weights, "head_weights": head_weights,
            "depth_tol": depth_tol, "estimator": plain(estimator),
        })
        self.matcher = instantiate(self.hparams.matcher)
        if matcher_weights:
            self.matcher.load_weights(matcher_weights)
        self.head = instantiate(self.hparams.model)
        if head_weights:
            try:
                weights = head_state_dict(head_weights)
            except (FileNotFoundError, ValueError) as err:
                raise type(err)(f"head_weights: {err}") from err
            self.head.load_state_dict(weights, strict=True)
        self.loss = instantiate(self.hparams.loss)
        self.match_loss = instantiate(self.hparams.match_loss)
        if freeze_matcher:
            self.matcher.requires_grad_(False)
        else:  # built in inference mode; Lightning keeps a module's mode at fit start
            self.matcher.train()
        self._init_metrics()

    def train(self, mode: bool = True) -> EndToEndModule:
        super().train(mode)
        if self.hparams.freeze_matcher:
            self.matcher.eval()
        return self

    # ------------------------------------------------------------------ matching
    def infer_matches(self, batch: dict[str, Any]) -> dict[str, Tensor]:
        """Inference matches (no gradient), padded (B, N, .) on the batch device."""
        with torch.no_grad():
            m = self.matcher(batch["image0"], batch["image1"], batch.get("mask0"),
                             batch.get("mask1"))
        padded = pad_matches(m, self.hparams.max_matches, min_length=MIN_MATCHES)
        return {k: v.to(batch["K0"].device) for k, v in padded.items()}

    def train_matches(self, batch: dict[str, Any]) -> tuple[dict[str, Tensor], Tensor,
                                                            dict[str, Tensor]]:
        """Differentiable predicted matches, L_match and its logs (training forward)."""
        spv = coarse_supervision(batch, depth_tol=self.hparams.depth_tol)
        out = self.matcher.forward_train(batch, spv)
        loss_match, logs = self.match_loss(out, spv)
        pred = ~out["gt_mask"]
        matches = Matches(out["kpts0"][pred], out["kpts1"][pred], out["b_ids"][pred],
                          out["tau"][pred], batch_size=batch["image0"].shape[0])
        padded = pad_matches(matches, self.hparams.max_matches, min_length=MIN_MATCHES)
        return padded, loss_match, logs

    # ------------------------------------------------------------------ steps
    def _head(self, batch: dict[str, Any], matches: dict[str, Tensor]) -> dict[str, Any]:
        return self.head(matches["x0"], matches["x1"], matches["tau"], matches["mask"],
                         batch["K0"], batch["K1"], tau_schema=self.matcher.tau_schema)

    def _log_dict(self, stage: str, logs: dict[str, Tensor], size: int) -> None:
        for key, value in logs.items():
            self.log(f"{stage}/{key}", value, batch_size=size, sync_dist=stage != "train")

    def _twg(self, batch: dict[str, Any], matches: dict[str, Tensor], out: dict[str, Any]
             ) -> tuple[Tensor, dict[str, Tensor]]:
        valid = out["converged"] & (matches["mask"].sum(-1) >= MIN_MATCHES)
        # the matches stand in for the batch's x0 / x1 / mask (read by the optional BCE term)
        return self.loss(out["F"], {**batch, **matches}, valid=valid, weights=out["weights"])

    def training_step(self, batch: dict[str, Any], batch_idx: int) -> Tensor:
        size = batch["image0"].shape[0]
        if self.hparams.freeze_matcher:
            matches, loss_match, match_logs = self.infer_matches(batch), None, {}
        else:
            matches, loss_match, match_logs = self.train_matches(batch)
        out = self._head(batch, matches)
        total, logs = self._twg(batch, matches, out)
        if loss_match is not None:
            total = total + self.hparams.lambda_match * loss_match.to(total.dtype)
            logs["loss_match"] = loss_match.detach()
        self.log("train/loss", total, prog_bar=True, batch_size=size)
        self._log_dict("train", {**logs, **{f"match/{k}": v for k, v in match_logs.items()}},
                       size)
        self.log("train/num_matches", matches["num_matches"].double().mean(), batch_size=size)
        self.log("train/solver_iters", out["iterations"].double().mean(), batch_size=size)
        return total

    def _eval_step(self, batch: dict[str, Any], stage: str) -> None:
        size = batch["image0"].shape[0]
        matches = self.infer_matches(batch)
        out = self._head(batch, matches)
        total, logs = self._twg(batch, matches, out)
        self.log(f"{stage}/loss", total, prog_bar=True, batch_size=size, sync_dist=True)
        self._log_dict(stage, logs, size)
        precision, counts = match_precision(matches["x0"], matches["x1"], matches["mask"],
                                            batch, self.hparams.epipolar_threshold)
        self.log(f"{stage}/precision", precision.mean(), batch_size=size, sync_dist=True)
        self.log(f"{stage}/num_matches", counts.double().mean(), batch_size=size,
                 sync_dist=True)
        self._score(stage, batch, matches, out, self.matcher.tau_schema)

    def configure_optimizers(self) -> dict[str, Any]:
        params = [p for p in self.parameters() if p.requires_grad]
        return optimizer_with_warmup(params, "adam", self.hparams.lr, self.hparams.weight_decay,
                                     self.hparams.warmup_steps)
