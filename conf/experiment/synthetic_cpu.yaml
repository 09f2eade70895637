# @package _global_
# The default job (python train.py): the geometry head on embedded synthetic data, sized
# for a 2-core CPU (~4 min of training). Shorter and hotter than the paper's schedule:
# lr 1e-3 instead of 1e-4, and the auxiliary inlier BCE switched on (lambda_cls, not in
# the paper) so the weights learn within a few hundred steps.
defaults:
  - override /trainer: cpu
  - override /data: synthetic

trainer:
  max_epochs: 4
module:
  lr: 1.0e-3
loss:
  lambda_cls: 1.0
solver:
  tol: 1.0e-6
