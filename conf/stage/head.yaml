# @package _global_
# Stage 2: the geometry head on the matches of a frozen matcher (module.matcher_weights).
defaults:
  - override /module: end2end
  - override /matcher: loftr
module:
  freeze_matcher: true
  lr: 1.0e-4
optimized_metric: val/auc@5
final_eval:
  enabled: false
