# @package _global_
# The DFE head on SIFT's matches of the hard rendered rooms (as rendered_sift_hard_ihls).
#   python train.py experiment=rendered_sift_hard_dfe [seed=S]
defaults:
  - rendered_sift_hard_ihls
  - override /model: dfe
  - override /estimator: dfe
