# @package _global_
# The DFE head on the hard rendered rooms (as rendered_lg_hard_ihls).
#   python train.py experiment=rendered_lg_hard_dfe [seed=S]
defaults:
  - rendered_lg_hard_ihls
  - override /model: dfe
  - override /estimator: dfe
