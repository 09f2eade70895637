# @package _global_
# Stage 2: the geometry head on the matches of a frozen matcher (module.matcher_weights).
defaults:
  - override /module: end2end
  - override /matcher: loftr
module:
  freeze_matcher: true
  lr: 1.0e-4
# the head reads the LoFTR matcher's tau (LoFTRMatcher.tau_schema; tests keep them equal)
model:
  tau_schema: [loftr.coarse_conf, loftr.coarse_desc_l2, loftr.coarse_desc_cos, loftr.fine_std]
optimized_metric: val/auc@5
final_eval:
  enabled: false
