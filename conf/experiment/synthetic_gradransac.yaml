# @package _global_
# The gradransac baseline on embedded synthetic data, sized for a 2-core CPU like synthetic_cpu:
# lr 1e-3 and the auxiliary inlier BCE (lambda_cls, not in the paper) switched on.
defaults:
  - override /trainer: cpu
  - override /data: synthetic
  - override /model: gradransac
  - override /loss: expected_twg

trainer:
  max_epochs: 4
module:
  lr: 1.0e-3
loss:
  lambda_cls: 1.0
