"""Weight-guided hypothesize-and-verify start F_0 of the learned geometry head (``guided``).

Why: robust refinement is only as good as its start (the paper, Sec. 3, citing Ikami et
al.). The weighted 8-point start of the paper averages over every match, so clusters of
mutually consistent wrong matches (a second moving object, a repeated-texture shift) that
g_init cannot tell from inliers by their side features drag F_0, and the refinement
inherits the bias. A consensus test separates them by geometry: the true motion is the
largest consistent set. The nets stay the same and stay differentiable:

1. H minimal samples of 8 matches per pair, drawn with probability proportional to
   gamma_0 = g_init(p, tau) (learned guidance, as in NG-RANSAC / ∇-RANSAC);
2. a linear 8-point F per sample (rank 2, in the head's working frame);
3. MSAC scoring, sum_n gamma_n min(d_n^2, theta^2) with d the Sampson distance in pixels,
   on up to ``score_points`` matches per pair drawn uniformly (a preemptive subset);
4. F_0 = weighted 8-point with weights gamma_0 * [d < theta] under the best hypothesis,
   re-selected ``refine_steps`` times (local optimisation). This is differentiable w.r.t.
   gamma_0, so g_init still gets the pose loss of F_0 through its weights.

Sampling is by inverse CDF of uniform numbers. In eval mode every pair of a batch reads the
same uniform stream, from a generator seeded with ``seed`` (and the scoring subset comes from
per-match keys that depend only on the match's index), so a pair gets the same samples alone
or in any batch, padded to any length: batched results equal one-at-a-time results. In
training mode each pair draws its own uniforms from the global generator.
"""

from __future__ import annotations

import torch
from torch import Tensor, nn

from twoview.errors import UsageError
from twoview.geometry import sampson_distance, weighted_eight_point
from twoview.geometry.hypotheses import minimal_sample_fundamentals, msac_cost
from twoview.models.frame import HeadFrame, StartFit

__all__ = ["GuidedStart"]

_SAMPLE = 8
# Floor on the sampling weights: a match the net zeroes can still be drawn, rarely.
_WEIGHT_FLOOR = 1e-4
# Uniforms of the eval-mode stream are drawn in blocks of this size (prefix-stable).
_BLOCK = 1024


def _inverse_cdf(prob: Tensor, mask: Tensor, u: Tensor) -> Tensor:
    """(B, K) int64 indices drawn with probability proportional to ``prob`` (B, N) (0 at
    padding) by inverting its cumulative sum at the uniforms ``u`` (B or 1, K)."""
    cdf = prob.cumsum(dim=1)
    idx = torch.searchsorted(cdf, (u * cdf[:, -1:]).expand(prob.shape[0], -1).contiguous(),
                             right=True)
    # u * total rounding up to total: the last valid match
    last = torch.where(mask, torch.arange(prob.shape[1], device=prob.device), 0).amax(1)
    return torch.minimum(idx, last[:, None])


class GuidedStart(nn.Module):
    """Weight-guided hypothesize-and-verify F_0 (see the module docstring).

    Args:
        num_hypotheses: H samples per pair in training mode.
        eval_num_hypotheses: H in eval mode (None = ``num_hypotheses``).
        threshold_px: MSAC threshold theta on the Sampson distance, pixels.
        score_points: matches per pair used for scoring (all valid when fewer).
        refine_steps: re-selections of the inliers after the first weighted fit (>= 0).
        seed: seed of the eval-mode sampling.
        guidance: sampling probabilities are proportional to gamma_0 ** guidance (0 draws
            uniformly over the valid matches).
        weighted_score: weight the MSAC terms by gamma_0 (False: plain MSAC).
    """

    def __init__(
        self, num_hypotheses: int = 128, eval_num_hypotheses: int | None = 4096,
        threshold_px: float = 3.0, score_points: int = 512, refine_steps: int = 5,
        seed: int = 0, guidance: float = 3.0, weighted_score: bool = False,
    ) -> None:
        super().__init__()
        if num_hypotheses < 1 or (eval_num_hypotheses is not None and eval_num_hypotheses < 1):
            raise UsageError(f"num_hypotheses, eval_num_hypotheses: must be >= 1, got "
                             f"{num_hypotheses}, {eval_num_hypotheses}")
        if not threshold_px > 0:
            raise UsageError(f"threshold_px: must be > 0, got {threshold_px}")
        if score_points < _SAMPLE or refine_steps < 0:
            raise UsageError(f"score_points >= {_SAMPLE} and refine_steps >= 0 required, got "
                             f"{score_points}, {refine_steps}")
        self.num_hypotheses = int(num_hypotheses)
        self.eval_num_hypotheses = (None if eval_num_hypotheses is None
                                    else int(eval_num_hypotheses))
        self.threshold_px = float(threshold_px)
        self.score_points = int(score_points)
        self.refine_steps = int(refine_steps)
        self.seed = int(seed)
        self.guidance = float(guidance)
        self.weighted_score = bool(weighted_score)

    def _uniforms(self, b: int, count: int, device: torch.device,
                  gen: torch.Generator | None) -> Tensor:
        """(B or 1, count) float64 uniforms in [0, 1): one stream per pair in training, the
        seeded stream shared by every pair in eval mode, read in fixed blocks so that its
        first k entries do not depend on ``count``."""
        if gen is None:
            return torch.rand(b, count, dtype=torch.float64, device=device)
        blocks = [torch.rand(_BLOCK, dtype=torch.float64, device=device, generator=gen)
                  for _ in range(-(-count // _BLOCK))]
        return torch.cat(blocks)[None, :count]

    def forward(self, frame: HeadFrame, gamma0: Tensor) -> StartFit:
        """F_0 of the head in its working frame (the search is uncalibrated: K is unused).

        Args:
            frame: the head's batch (at least 8 valid matches per pair).
            gamma0: (B, N) g_init weights in [0, 1], 0 at padding.

        Returns:
            ``StartFit(Fc, inliers=...)``: (B, 3, 3) frame F_0 (unit Frobenius),
            differentiable w.r.t. gamma0, the weighted 8-point fit on the final consensus
            set, and that set (B, N) bool.
        """
        c0, c1, T0, T1, x0, x1 = frame.c0, frame.c1, frame.T0, frame.T1, frame.x0, frame.x1
        gamma, mask = gamma0, frame.mask
        b, n = gamma.shape
        f64 = torch.float64
        h = (self.eval_num_hypotheses if not self.training and self.eval_num_hypotheses
             else self.num_hypotheses)
        gen = None if self.training else torch.Generator(gamma.device).manual_seed(self.seed)
        with torch.no_grad():
            m = mask != 0
            prob = torch.where(m, gamma.detach().to(f64).clamp_min(_WEIGHT_FLOOR) ** self.guidance,
                               torch.zeros((), dtype=f64, device=gamma.device))
            idx = _inverse_cdf(prob, m, self._uniforms(b, h * _SAMPLE, gamma.device, gen))
            Fc_h, ok = minimal_sample_fundamentals(c0, c1, idx.reshape(b, h, _SAMPLE))
            F_pix = T1[:, None].mT @ Fc_h @ T0[:, None]
            s_idx = self._score_subset(m, gen)
            take = s_idx[..., None].expand(-1, -1, 2)
            score_w = gamma.detach().gather(1, s_idx) if self.weighted_score else None
            cost = msac_cost(F_pix, x0.gather(1, take), x1.gather(1, take), m.gather(1, s_idx),
                             self.threshold_px, weights=score_w)
            cost = torch.where(ok, cost, torch.full_like(cost, float("inf")))
            best = cost.argmin(dim=1)
            F_best = F_pix[torch.arange(b, device=gamma.device), best]
        inliers = self._inliers(x0, x1, F_best, m)
        Fc = weighted_eight_point(c0, c1, gamma.to(f64) * inliers)
        for _ in range(self.refine_steps):
            with torch.no_grad():
                inliers = self._inliers(x0, x1, T1.mT @ Fc.detach() @ T0, m)
            Fc = weighted_eight_point(c0, c1, gamma.to(f64) * inliers)
        # too small a consensus set: the plain weighted 8-point start of the paper
        few = inliers.sum(-1) < _SAMPLE
        if bool(few.any()):
            Fc = torch.where(few[:, None, None], weighted_eight_point(c0, c1, gamma.to(f64)), Fc)
        return StartFit(Fc, inliers=inliers)

    def _score_subset(self, mask: Tensor, gen: torch.Generator | None) -> Tensor:
        """(B, S) ascending indices of the scoring matches: S valid ones uniformly without
        replacement (the S smallest of per-match uniform keys), padding once they run out."""
        b, n = mask.shape
        s = min(self.score_points, n)
        if s == n:
            return torch.arange(n, device=mask.device).expand(b, n)
        keys = torch.where(mask, self._uniforms(b, n, mask.device, gen), 2.0)
        return keys.topk(s, dim=1, largest=False).indices.sort(dim=1).values

    def _inliers(self, x0: Tensor, x1: Tensor, F_pix: Tensor, mask: Tensor) -> Tensor:
        """(B, N) bool consensus set: valid matches within theta of F_pix (Sampson, px)."""
        d = sampson_distance(x0.detach().to(torch.float64), x1.detach().to(torch.float64),
                             F_pix.detach().to(torch.float64))
        return mask & (d < self.threshold_px)

    def extra_repr(self) -> str:
        return (f"num_hypotheses={self.num_hypotheses}, "
                f"eval_num_hypotheses={self.eval_num_hypotheses}, "
                f"threshold_px={self.threshold_px:g}, score_points={self.score_points}, "
                f"refine_steps={self.refine_steps}, seed={self.seed}")
