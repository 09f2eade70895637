# @package _global_
# The ∇-RANSAC head on SIFT's matches of the hard rendered rooms (as
# rendered_lg_hard_gradransac, with data=rendered_sift_hard's cache).
#   python train.py experiment=rendered_sift_hard_gradransac [seed=S]
defaults:
  - rendered_sift_hard_ihls
  - override /model: gradransac
  - override /loss: expected_twg
  - override /estimator: gradransac

loss:
  lambda_cls: 1.0
