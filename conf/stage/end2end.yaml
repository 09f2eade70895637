# @package _global_
# Stage 3: matcher and geometry head trained jointly, L = L_twg + lambda * L_match.
defaults:
  - override /module: end2end
  - override /matcher: loftr
module:
  freeze_matcher: false
  lambda_match: 1.0
  lr: 1.0e-5
# the head reads the LoFTR matcher's tau (LoFTRMatcher.tau_schema; tests keep them equal)
model:
  tau_schema: [loftr.coarse_conf, loftr.coarse_desc_l2, loftr.coarse_desc_cos, loftr.fine_std]
optimized_metric: val/auc@5
final_eval:
  enabled: false
