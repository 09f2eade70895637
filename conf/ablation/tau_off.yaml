# @package _global_
# One-at-a-time ablation of the side features tau: fed as zeros (default: fed).
defaults:
  - base/measure

model:
  use_tau: false
ablation:
  knob: tau
  key: model.use_tau
  value: ${model.use_tau}
