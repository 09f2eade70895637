# @package _global_
# CPU twin of the gradransac rows (megadepth_gradransac, scannet_gradransac): the ∇-RANSAC
# head and its expected loss in place of the default job's IHLS head, on the same embedded
# synthetic data and schedule, with the default job's auxiliary inlier BCE (lambda_cls).
#   python train.py experiment=synthetic_gradransac ; python eval.py estimator=gradransac ckpt=PATH
defaults:
  - override /model: gradransac
  - override /loss: expected_twg

loss:
  lambda_cls: 1.0
