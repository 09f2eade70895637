# @package _global_
# Stage 1 of the paper's schedule: LoFTR from scratch (L_match only).
defaults:
  - override /module: matcher
  - override /matcher: loftr
optimized_metric: val/precision
final_eval:
  enabled: false
