"""LoFTR's training losses: focal loss on the coarse dual-softmax, std-weighted fine l2.

Coarse (``loss_c``), on the (B, L0, L1) confidences ``c`` (clamped to [1e-6, 1 - 1e-6])
against the ground truth of :func:`coarse_supervision`::

    pos_weight * mean_{gt}   -alpha (1 - c)^gamma log(c)
  + neg_weight * mean_{~gt}  -alpha c^gamma log(1 - c)

where both means run over the valid cell pairs when the supervision carries cell masks. A
term without any entry is 0 (LoFTR plants one dummy entry with weight 0 instead).

Fine (``loss_f``), on the matches of :meth:`LoFTRMatcher.forward_train` whose ground-truth
offset lies in the window (``max(|expec_f_gt|) < fine_correct_thr``)::

    mean_{correct}  w * ||expec_f[:, :2] - expec_f_gt||^2,   w = (1 / std) / mean(1 / std)

with ``std`` clamped at 1e-10 and the weights detached (so that the loss cannot shrink by
raising the std) and normalised over all M matches, as in LoFTR. No correct entry gives 0.

Example:
    >>> spv = coarse_supervision(batch)
    >>> out = matcher.forward_train(batch, spv)
    >>> total, logs = LoFTRLoss()(out, spv)
    >>> total.backward()
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

import torch
from torch import Tensor, nn

from twoview.errors import UsageError
from twoview.models.matchers.loftr_supervision import check_tensor_shape, fine_supervision

__all__ = ["LoFTRLoss"]

_CLAMP = 1e-6


class LoFTRLoss(nn.Module):
    """LoFTR's coarse focal loss and fine std-weighted l2 loss (module docstring).

    Args:
        coarse_weight: weight of ``loss_c`` in the total.
        fine_weight: weight of ``loss_f`` in the total.
        focal_alpha: focal loss alpha (0.25 in LoFTR).
        focal_gamma: focal loss gamma (2 in LoFTR).
        pos_weight: weight of the positive coarse term.
        neg_weight: weight of the negative coarse term.
        fine_correct_thr: fine entries count when ``max(|expec_f_gt|)`` is below this
            (window units: 1 is the window edge).

    Call with ``(out, supervision)``: ``out`` from :meth:`LoFTRMatcher.forward_train`,
    ``supervision`` from :func:`coarse_supervision`. Returns ``(total, logs)``: the scalar
    loss, and detached ``loss_c``, ``loss_f``, ``num_gt`` (mean per pair) and
    ``coarse_precision`` (fraction of the predicted, non-padded coarse matches that are
    ground-truth matches; 0 without predictions).
    """

    def __init__(self, coarse_weight: float = 1.0, fine_weight: float = 1.0,
                 focal_alpha: float = 0.25, focal_gamma: float = 2.0, pos_weight: float = 1.0,
                 neg_weight: float = 1.0, fine_correct_thr: float = 1.0) -> None:
        super().__init__()
        if focal_gamma < 0:
            raise UsageError(f"focal_gamma must be >= 0, got {focal_gamma}")
        if fine_correct_thr <= 0:
            raise UsageError(f"fine_correct_thr must be > 0, got {fine_correct_thr}")
        self.coarse_weight, self.fine_weight = float(coarse_weight), float(fine_weight)
        self.focal_alpha, self.focal_gamma = float(focal_alpha), float(focal_gamma)
        self.pos_weight, self.neg_weight = float(pos_weight), float(neg_weight)
        self.fine_correct_thr = float(fine_correct_thr)

    def coarse_loss(self, conf_matrix: Tensor, conf_gt: Tensor,
                    valid: Tensor | None = None) -> Tensor:
        """Focal loss of the coarse confidences.

        Args:
            conf_matrix: (B, L0, L1) dual-softmax confidences in [0, 1].
            conf_gt: (B, L0, L1) bool ground-truth matches.
            valid: optional (B, L0, L1) bool cell pairs that count (both cells valid).

        Returns:
            scalar loss (0, still attached to ``conf_matrix``, when no entry counts).
        """
        shape = tuple(check_tensor_shape("conf_matrix", conf_matrix, (None, None, None)).shape)
        check_tensor_shape("conf_gt", conf_gt, shape)
        pos = conf_gt.to(conf_matrix.device).bool()
        neg = ~pos
        if valid is not None:
            valid = check_tensor_shape("valid", valid, shape).to(conf_matrix.device).bool()
            pos, neg = pos & valid, neg & valid
        c = conf_matrix.clamp(_CLAMP, 1.0 - _CLAMP)
        a, g = self.focal_alpha, self.focal_gamma
        loss_pos = -a * (1.0 - c).pow(g) * c.log()
        loss_neg = -a * c.pow(g) * (1.0 - c).log()
        # masked sums instead of indexing keep an empty term a graph-connected 0
        mean_pos = torch.where(pos, loss_pos, 0.0).sum() / pos.sum().clamp(min=1)
        mean_neg = torch.where(neg, loss_neg, 0.0).sum() / neg.sum().clamp(min=1)
        return self.pos_weight * mean_pos + self.neg_weight * mean_neg

    def fine_loss(self, expec_f: Tensor, expec_f_gt: Tensor) -> Tensor:
        """Inverse-std weighted l2 of the fine offsets inside the window.

        Args:
            expec_f: (M, 3) predicted ``[dx, dy, std]`` (window units).
            expec_f_gt: (M, 2) ground-truth offsets (:func:`fine_supervision`).

        Returns:
            scalar loss (0, still attached to ``expec_f``, without a correct entry).
        """
        m = check_tensor_shape("expec_f", expec_f, (None, 3)).shape[0]
        gt = check_tensor_shape("expec_f_gt", expec_f_gt, (m, 2)).to(expec_f)
        if m == 0:
            return expec_f.sum() * 0.0
        correct = gt.abs().amax(dim=1) < self.fine_correct_thr
        inv_std = 1.0 / expec_f[:, 2].clamp(min=1e-10)
        weight = (inv_std / inv_std.mean()).detach()
        l2 = (expec_f[:, :2] - gt).pow(2).sum(dim=1)
        return torch.where(correct, l2 * weight, 0.0).sum() / correct.sum().clamp(min=1)

    def forward(self, out: Mapping[str, Any],
                supervision: Mapping[str, Any]) -> tuple[Tensor, dict[str, Tensor]]:
        """Total loss and logs (class docstring).

        Args:
            out: ``conf_matrix`` (B, L0, L1), ``expec_f`` (M, 3), ``b_ids``, ``i_ids``,
                ``j_ids`` (M,) int64, ``gt_mask`` (M,) bool.
            supervision: ``conf_gt`` (B, L0, L1), ``w_pt0_i``, ``pt1_i``, ``num_gt`` (B,) and
                optionally ``mask0_c`` (B, L0), ``mask1_c`` (B, L1).

        Returns:
            ``(total, logs)``.
        """
        conf_matrix = out["conf_matrix"]
        b, l0, l1 = check_tensor_shape("out['conf_matrix']", conf_matrix, (None, None, None)).shape
        conf_gt = check_tensor_shape("supervision['conf_gt']", supervision["conf_gt"], (b, l0, l1))
        valid = None
        if supervision.get("mask0_c") is not None:
            m0 = check_tensor_shape("supervision['mask0_c']", supervision["mask0_c"], (b, l0))
            m1 = check_tensor_shape("supervision['mask1_c']", supervision["mask1_c"], (b, l1))
            valid = m0[:, :, None] & m1[:, None, :]
        loss_c = self.coarse_loss(conf_matrix, conf_gt, valid)

        b_ids, i_ids, j_ids = out["b_ids"], out["i_ids"], out["j_ids"]
        expec_f_gt = fine_supervision(supervision, b_ids, i_ids, j_ids)
        loss_f = self.fine_loss(out["expec_f"], expec_f_gt.to(out["expec_f"].device))
        total = self.coarse_weight * loss_c + self.fine_weight * loss_f

        with torch.no_grad():
            m = check_tensor_shape("out['b_ids']", b_ids, (None,)).shape[0]
            gt_mask = check_tensor_shape("out['gt_mask']", out["gt_mask"], (m,)).bool()
            hit = conf_gt.to(b_ids.device)[b_ids, i_ids, j_ids][~gt_mask]
            precision = hit.float().mean() if hit.numel() else torch.zeros((), device=hit.device)
            logs = {
                "loss_c": loss_c.detach(), "loss_f": loss_f.detach(),
                "num_gt": supervision["num_gt"].float().mean(),
                "coarse_precision": precision,
            }
        return total, logs
