# @package _global_
# The ∇-RANSAC head and its expected loss on the cached LightGlue matches of rendered rooms
# (as rendered_lg_ihls), with the auxiliary inlier BCE of synthetic_gradransac.
#   python train.py experiment=rendered_lg_gradransac [data.match_cache_dir=DIR]
defaults:
  - rendered_lg_ihls
  - override /model: gradransac
  - override /loss: expected_twg
  - override /estimator: gradransac
loss:
  lambda_cls: 1.0
