"""∇-RANSAC (Wei et al. 2023) as a trainable head, and its expected-loss supervision.

Training-time pipeline (:class:`GradRansacHead`):

1. **Importance scores.** A :class:`~twoview.models.WeightNet` on the same inputs as IHLS's
   g_init (Hartley-normalised coordinates and tau, 8 channels) stands in for CLNet: its
   logit l_n gives the sampling distribution p_n = softmax_valid(l) and its sigmoid the
   per-match weight returned in ``"weights"`` (votes, optional inlier BCE).
2. **Differentiable sampling.** Each of H hypotheses draws a minimal sample of k = 8
   distinct matches by Gumbel-top-k on log p + g (without replacement). Straight-through
   Gumbel-softmax: the forward pass uses the hard k-hot indicator, the backward pass the
   relaxed k * softmax((log p + g) / tau_gumbel).
3. **Solve.** B x H weighted 8-point solves with those (k-hot) weights, batched.
4. **MSAC scoring.** s_h = mean over valid matches of 1 - min(d^2, theta^2) / theta^2 (d:
   Sampson distance in pixels, theta = ``inlier_threshold_px``), and hypothesis
   probabilities q_h = softmax_h(s_h / ``score_temperature``) (:func:`msac_scores`).

Output contract: ``"F"`` holds the H hypotheses sorted by ascending score, so ``F[-1]`` is the
top-scoring one (what GeometryHeadModule's validation and a plain estimator evaluate), plus
``"hypotheses"`` (B, H, 3, 3) and ``"hypothesis_probs"`` (B, H) in that order. With the
plain :class:`~twoview.losses.TwoViewLoss` the mean over the F list is the expectation
under *uniform* hypothesis probabilities; :class:`ExpectedTwoViewLoss` takes it under q.
It recomputes q from the F list and the batch's matches with the same :func:`msac_scores`
(a pure function of them), so it needs no side channel and GeometryHeadModule is
unchanged; its threshold and temperature must equal the head's (the configs interpolate).

Inference (the ``gradransac`` estimator): MAGSAC++ on the matches ordered by importance.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import Any

import torch
from torch import Tensor, nn

from twoview.errors import UsageError
from twoview.geometry import fundamental_from_essential, skew, weighted_eight_point
from twoview.geometry.hypotheses import msac_cost
from twoview.losses import TwoViewLoss
from twoview.models.head import INIT_CHANNELS, check_matches, hartley_features
from twoview.models.tau_schema import check_tau_schema, resolve_tau_schema
from twoview.models.weightnet import WeightNet

__all__ = ["ExpectedTwoViewLoss", "GradRansacHead", "gumbel_topk_khot", "msac_scores"]


def msac_scores(
    F: Tensor, x0: Tensor, x1: Tensor, mask: Tensor, threshold_px: float
) -> Tensor:
    """Soft MSAC score of each hypothesis: mean_valid (1 - min(d^2, theta^2) / theta^2).

    Args:
        F: (B, H, 3, 3) pixel fundamental matrices.
        x0, x1: (B, N, 2) pixel matches.
        mask: (B, N) bool, True at valid matches.
        threshold_px: MSAC threshold theta in pixels (Sampson distance).

    Returns:
        (B, H) scores in [0, 1], float64; differentiable w.r.t. F.
    """
    m = (mask != 0).to(x0.device)
    cost = msac_cost(F, x0, x1, m, threshold_px)
    count = m.sum(-1, keepdim=True).clamp_min(1).to(torch.float64)
    return 1.0 - cost / (float(threshold_px) ** 2 * count)


def gumbel_topk_khot(log_p: Tensor, mask: Tensor, k: int, tau: float, num: int) -> Tensor:
    """Straight-through Gumbel-top-k: ``num`` k-hot samples without replacement per row.

    Args:
        log_p: (B, N) log sampling probabilities (any finite values at valid entries).
        mask: (B, N) bool, True at valid entries (at least k per row).
        k: sample size.
        tau: temperature of the relaxation used in the backward pass.
        num: number H of samples per row.

    Returns:
        (B, H, N) weights whose value is the hard k-hot indicator (exactly 0 at padding and
        at unselected entries, 1 at the k selected ones) and whose gradient is that of
        k * softmax_valid((log p + g) / tau).
    """
    m = (mask != 0)[:, None].expand(-1, num, -1)
    u = torch.rand(m.shape, dtype=log_p.dtype, device=log_p.device).clamp(1e-12, 1 - 1e-12)
    z = log_p[:, None] - torch.log(-torch.log(u))
    z = torch.where(m, z, torch.full_like(z, float("-inf")))
    idx = z.detach().topk(k, dim=-1).indices
    hard = torch.zeros_like(z).scatter(-1, idx, 1.0)
    hard = torch.where(m, hard, torch.zeros_like(hard))
    soft = k * torch.softmax(z / tau, dim=-1)
    soft = torch.where(m, soft, torch.zeros_like(soft))
    return hard + (soft - soft.detach())


class GradRansacHead(nn.Module):
    """∇-RANSAC training head: importance net, Gumbel hypothesis sampling, MSAC scoring.

    See the module docstring for the pipeline and the output ordering.

    Args:
        scorer: importance net with ``in_channels == INIT_CHANNELS`` (8); a WeightNet
            stands in for CLNet.
        num_hypotheses: H hypotheses per pair.
        sample_size: minimal sample size k (8-point solver, so >= 8).
        tau: Gumbel-softmax temperature of the straight-through relaxation.
        inlier_threshold_px: MSAC threshold on the Sampson distance, pixels.
        score_temperature: temperature of the softmax over MSAC scores (scores in [0, 1]).
        use_tau: feed the side features tau (zeros otherwise).
        tau_schema: channel names of the tau read (None: synthetic); ``forward`` refuses
            tau of another stated schema (:mod:`twoview.models.tau_schema`).
    """

    def __init__(
        self,
        scorer: WeightNet,
        num_hypotheses: int = 64,
        sample_size: int = 8,
        tau: float = 1.0,
        inlier_threshold_px: float = 3.0,
        score_temperature: float = 0.05,
        use_tau: bool = True,
        tau_schema: Sequence[str] | None = None,
    ) -> None:
        super().__init__()
        if scorer.in_channels != INIT_CHANNELS:
            raise UsageError(f"scorer: expected in_channels={INIT_CHANNELS}, "
                             f"got {scorer.in_channels}")
        if num_hypotheses < 1 or sample_size < 8:
            raise UsageError(f"num_hypotheses >= 1 and sample_size >= 8 required, got "
                             f"{num_hypotheses}, {sample_size}")
        if not (tau > 0 and inlier_threshold_px > 0 and score_temperature > 0):
            raise UsageError("tau, inlier_threshold_px and score_temperature must be > 0")
        self.scorer = scorer
        self.num_hypotheses = int(num_hypotheses)
        self.sample_size = int(sample_size)
        self.tau = float(tau)
        self.inlier_threshold_px = float(inlier_threshold_px)
        self.score_temperature = float(score_temperature)
        self.use_tau = bool(use_tau)
        self.tau_schema = resolve_tau_schema(tau_schema)

    def logits(self, x0: Tensor, x1: Tensor, tau: Tensor, mask: Tensor) -> Tensor:
        """Importance logits of the matches.

        Args:
            x0, x1: (B, N, 2) pixel matches.
            tau: (B, N, 4) side features.
            mask: (B, N) bool.

        Returns:
            (B, N) float64 logits, 0 at padding (higher = more likely an inlier).
        """
        m = mask != 0
        base = hartley_features(x0, x1, tau, m, self.use_tau)
        return self.scorer.logits(base, m).to(torch.float64)

    def forward(
        self,
        x0: Tensor,
        x1: Tensor,
        tau: Tensor,
        mask: Tensor,
        K0: Tensor | None = None,
        K1: Tensor | None = None,
        *,
        tau_schema: Any = None,
    ) -> dict[str, Any]:
        """Sample, solve and score H hypotheses per pair.

        Args:
            x0: (B, N, 2) pixel coordinates in view 0, N >= 8 (>= 8 valid per pair).
            x1: (B, N, 2) matching pixel coordinates in view 1.
            tau: (B, N, 4) side features.
            mask: (B, N) bool, True at valid matches.
            K0, K1: unused (uncalibrated 8-point), accepted for the contract.
            tau_schema: the channel names of ``tau`` (None: not checked).

        Returns:
            dict with ``"F"``: list of H (B, 3, 3) unit-Frobenius pixel F's sorted by
            ascending MSAC score (``F[-1]`` best); ``"hypotheses"``: (B, H, 3, 3) the same,
            stacked; ``"hypothesis_probs"``: (B, H) softmax of the scores; ``"scores"``:
            (B, H) MSAC scores; ``"E"``: None; ``"weights"``: [(B, N) sigmoid importance,
            0 at padding]; ``"iterations"``: (B, H-1) int64 zeros; ``"kkt_residual"``:
            (B, H-1) zeros; ``"degenerate"``: (B, H-1) bool, non-finite hypotheses
            F[1:]; ``"converged"``: (B,) bool, every hypothesis finite.
        """
        check_matches(x0, x1, tau, mask, self.sample_size)
        b, n = x0.shape[:2]
        check_tau_schema(self.tau_schema, tau_schema, self.use_tau)
        f64 = torch.float64
        h, k = self.num_hypotheses, self.sample_size
        m = mask != 0
        zero = torch.zeros((), dtype=f64, device=x0.device)
        x0d = torch.where(m[..., None], x0.to(f64), zero)
        x1d = torch.where(m[..., None], x1.to(f64), zero)
        logit = self.logits(x0, x1, tau, m)
        log_p = torch.log_softmax(torch.where(m, logit, torch.full_like(logit, -1e30)), -1)
        log_p = torch.where(m, log_p, zero)
        sample_w = gumbel_topk_khot(log_p, m, k, self.tau, h)  # (B, H, N)
        xe0 = x0d[:, None].expand(b, h, n, 2).reshape(b * h, n, 2)
        xe1 = x1d[:, None].expand(b, h, n, 2).reshape(b * h, n, 2)
        hyp = weighted_eight_point(xe0, xe1, sample_w.reshape(b * h, n)).reshape(b, h, 3, 3)
        finite = torch.isfinite(hyp).flatten(2).all(-1)
        hyp = torch.where(finite[..., None, None], hyp, torch.zeros_like(hyp))
        scores = msac_scores(hyp, x0d, x1d, m, self.inlier_threshold_px)
        scores = torch.where(finite, scores, torch.full_like(scores, -1.0))
        order = scores.detach().argsort(dim=-1)  # ascending: best last
        hyp = hyp.gather(1, order[..., None, None].expand(b, h, 3, 3))
        scores = scores.gather(1, order)
        finite = finite.gather(1, order)
        probs = torch.softmax(scores / self.score_temperature, dim=-1)
        dtype = x0.dtype if x0.is_floating_point() else torch.get_default_dtype()
        weight = torch.where(m, torch.sigmoid(logit), zero)
        return {
            "F": [hyp[:, i].to(dtype) for i in range(h)],
            "hypotheses": hyp.to(dtype),
            "hypothesis_probs": probs,
            "scores": scores,
            "E": None,
            "weights": [weight.to(dtype)],
            "iterations": torch.zeros(b, h - 1, dtype=torch.int64, device=x0.device),
            "kkt_residual": torch.zeros(b, h - 1, dtype=f64, device=x0.device),
            "degenerate": ~finite[:, 1:],
            "converged": finite.all(-1),
        }

    def extra_repr(self) -> str:
        return (f"num_hypotheses={self.num_hypotheses}, sample_size={self.sample_size}, "
                f"tau={self.tau:g}, inlier_threshold_px={self.inlier_threshold_px:g}, "
                f"score_temperature={self.score_temperature:g}, use_tau={self.use_tau}")


class ExpectedTwoViewLoss(TwoViewLoss):
    """L_twg as an expectation over hypotheses: sum_h q_h L_twg(F_h), mean over good pairs.

    q = softmax_h(msac_scores(F_h) / score_temperature), recomputed from the F list (the
    H hypotheses of :class:`GradRansacHead`) and ``batch["x0"], ["x1"], ["mask"]``; it is
    differentiable, so the gradient also moves probability towards low-loss hypotheses.
    Bad pairs (``valid`` False, non-finite F or loss) are handled as in TwoViewLoss:
    replaced by the ground truth and excluded. The optional inlier BCE (``lambda_cls``)
    applies to ``weights`` unchanged.

    Args:
        inlier_threshold_px: MSAC threshold; must equal the head's.
        score_temperature: softmax temperature; must equal the head's.
        lambda_cls: weight of the inlier BCE; off by default, as in the ∇-RANSAC paper and
            conf/loss/expected_twg.yaml (:class:`TwoViewLoss` has it on).
        **kwargs: the other :class:`TwoViewLoss` arguments.
    """

    def __init__(
        self, inlier_threshold_px: float = 3.0, score_temperature: float = 0.05,
        lambda_cls: float = 0.0, **kwargs: Any,
    ) -> None:
        super().__init__(lambda_cls=lambda_cls, **kwargs)
        if not (inlier_threshold_px > 0 and score_temperature > 0):
            raise UsageError("inlier_threshold_px and score_temperature must be > 0")
        self.inlier_threshold_px = float(inlier_threshold_px)
        self.score_temperature = float(score_temperature)

    def forward(
        self, F_list: Sequence[Tensor], batch: Mapping[str, Any], valid: Tensor | None = None,
        weights: Sequence[Tensor] | None = None,
    ) -> tuple[Tensor, dict[str, Tensor]]:
        """Evaluate the expected loss.

        Args:
            F_list: H (B, 3, 3) hypotheses in pixels.
            batch: as for :meth:`TwoViewLoss.forward`, plus ``x0``, ``x1`` (B, N, 2) and
                ``mask`` (B, N) (the matches the hypotheses are scored on).
            valid: optional (B,) bool.
            weights: per-match weights, needed only when ``lambda_cls > 0``.

        Returns:
            total (scalar) and detached logs ``loss/total``, ``loss/pose``, ``loss/epi``,
            ``loss/trans``, ``loss/rot`` (expectations), ``loss/twg_best`` (the top-q
            hypothesis), ``hyp/max_prob``, ``n_bad_pairs``, ``frac_converged``.
        """
        self._check(F_list, batch, valid)
        f64 = torch.float64
        device = F_list[0].device
        b = F_list[0].shape[0]
        T = batch["T_0to1"].to(device=device, dtype=f64)
        K0 = batch["K0"].to(device=device, dtype=f64)
        K1 = batch["K1"].to(device=device, dtype=f64)
        gt = {"K0": K0, "K1": K1, "R": T[:, :3, :3], "t": T[:, :3, 3],
              "x0": batch["x0_gt"].to(device=device, dtype=f64),
              "x1": batch["x1_gt"].to(device=device, dtype=f64)}
        for v in ("0", "1"):
            Kinv = torch.linalg.inv(gt["K" + v])
            gt[f"x{v}n"] = gt["x" + v] @ Kinv[:, :2, :2].mT + Kinv[:, None, :2, 2]
        F_gt = fundamental_from_essential(skew(gt["t"]) @ gt["R"], K0, K1)

        Fs = torch.stack([F.to(f64) for F in F_list], dim=1)  # (B, H, 3, 3)
        h = Fs.shape[1]
        flag = torch.ones(b, dtype=torch.bool, device=device) if valid is None else valid != 0
        good = flag.to(device) & torch.isfinite(Fs).flatten(1).all(-1)
        F_safe = torch.where(good[:, None, None, None], Fs, F_gt[:, None])
        rep = {key: val.repeat_interleave(h, dim=0) for key, val in gt.items()}
        ang_t, ang_r, epi = self._terms(F_safe.reshape(b * h, 3, 3), rep)
        terms = torch.stack([ang_t, ang_r, epi], dim=-1).reshape(b, h, 3)
        q = torch.softmax(msac_scores(F_safe, batch["x0"].to(device), batch["x1"].to(device),
                                      batch["mask"].to(device), self.inlier_threshold_px)
                          / self.score_temperature, dim=-1)
        good = good & torch.isfinite(terms).flatten(1).all(-1) & torch.isfinite(q).all(-1)
        terms = torch.where(good[:, None, None], terms, torch.zeros_like(terms))
        q = torch.where(good[:, None], q, torch.full_like(q, 1.0 / h))
        ang_t, ang_r, epi = terms.unbind(-1)  # (B, H)
        pose = ang_t + self.lambda_rot * ang_r
        twg = pose + self.lambda_epi * epi
        denom = good.sum().clamp_min(1).to(f64)

        def expect(x: Tensor) -> Tensor:  # (B, H) -> scalar, bad pairs count 0
            e = (q * x).sum(-1)
            return torch.where(good, e, torch.zeros_like(e)).sum() / denom

        total = expect(twg)
        best = q.detach().argmax(-1, keepdim=True)
        twg_best = torch.where(good, twg.gather(1, best)[:, 0], torch.zeros_like(good, dtype=f64))
        logs = {
            "loss/total": total.detach(),
            "loss/pose": expect(pose).detach(),
            "loss/epi": expect(epi).detach(),
            "loss/trans": expect(ang_t).detach(),
            "loss/rot": expect(ang_r).detach(),
            "loss/twg_best": (twg_best.sum() / denom).detach(),
            "hyp/max_prob": q.amax(-1).mean().detach(),
            "n_bad_pairs": (b - good.sum()).to(f64).detach(),
            "frac_converged": flag.to(f64).mean().detach(),
        }
        total = self.add_classification(total, logs, weights, batch, F_gt)
        return total.to(F_list[0].dtype), logs
