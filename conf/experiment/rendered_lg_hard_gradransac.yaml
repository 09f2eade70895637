# @package _global_
# The ∇-RANSAC head and its expected loss on the hard rendered rooms (as
# rendered_lg_hard_ihls), with the auxiliary inlier BCE of synthetic_gradransac.
#   python train.py experiment=rendered_lg_hard_gradransac [seed=S]
defaults:
  - rendered_lg_hard_ihls
  - override /model: gradransac
  - override /loss: expected_twg
  - override /estimator: gradransac
loss:
  lambda_cls: 1.0
