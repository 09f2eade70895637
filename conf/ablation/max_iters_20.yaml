# @package _global_
# One-at-a-time ablation of the IHLS iteration cap K of each solve in training (default 100).
defaults:
  - base/measure

solver:
  max_iters: 20
ablation:
  knob: max_iters
  key: solver.max_iters
  value: ${solver.max_iters}
