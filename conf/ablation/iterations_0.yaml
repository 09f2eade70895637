# @package _global_
# One-at-a-time ablation of the refinement steps M (default 2); learned@paper runs M IHLS steps.
defaults:
  - base/measure

model:
  iterations: 0
ablation:
  knob: M
  key: model.iterations
  value: ${model.iterations}
