# @package _global_
# Paper table row: IHLS geometry head (ours), scannet1500.
# Trained in stage 2 as base/scannet_train says.
#   python train.py experiment=scannet_ihls data.root=TRAIN_ROOT data.index=INDEX loftr_weights=CKPT
#   python eval.py experiment=scannet_ihls data.root=TEST_ROOT data.index=INDEX loftr_weights=CKPT ckpt=PATH
defaults:
  - base/scannet_train
  # F_0 and M as in the paper: the weighted 8-point, M = iterations at evaluation too
  - override /model/start: eight_point
  - override /estimator: learned

model:
  eval_iterations: null
