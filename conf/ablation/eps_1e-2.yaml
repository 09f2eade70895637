# @package _global_
# One-at-a-time ablation of the smoothing eps (default 1e-6).
defaults:
  - base/measure

solver:
  eps: 1.0e-2
ablation:
  knob: eps
  key: solver.eps
  value: ${solver.eps}
