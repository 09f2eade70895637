# @package _global_
# One-at-a-time ablation of the robustness exponent p (default 0.5).
defaults:
  - base/measure

solver:
  p: 1.0
ablation:
  knob: p
  key: solver.p
  value: ${solver.p}
