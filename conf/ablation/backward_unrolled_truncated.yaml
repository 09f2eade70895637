# @package _global_
# One-at-a-time ablation of the backward: autograd through 5 reweighting steps taken from
# the detached solution (truncated backpropagation; default implicit). Another depth:
# solver.unroll_depth=K.
defaults:
  - base/measure

solver:
  backward: unrolled
  unroll_depth: 5
ablation:
  knob: backward
  key: solver.backward
  value: unrolled@${solver.unroll_depth}
