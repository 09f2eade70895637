# @package _global_
# One-at-a-time ablation of the backward: autograd through every IHLS iteration (default implicit).
defaults:
  - base/measure

solver:
  backward: unrolled
ablation:
  knob: backward
  key: solver.backward
  value: ${solver.backward}
