# @package _global_
# What every trained scannet_* row shares: scannet training data, 8-GPU DDP, the paper's loss
# (lambda_rot 10, lambda_epi 1e-3, no auxiliary inlier BCE), IHLS tol 1e-8 and the
# schedule of stage 2 (stage=head: the head on the matches of the frozen LoFTR), 64 epochs
# at a total batch of 32 (4 per GPU x 8), Adam lr 1e-4. The e2e and matcher rows
# override the stage and its schedule.
defaults:
  - scannet
  - override /data: scannet
  - override /stage: head
  - override /trainer: ddp

data:
  batch_size: 4
trainer:
  max_epochs: 64
module:
  lr: 1.0e-4
  epipolar_threshold: 5.0e-4
loss:
  lambda_rot: 10.0
  lambda_epi: 1.0e-3
  lambda_cls: 0.0
solver:
  tol: 1.0e-8
