# @package _global_
# Paper table row: IHLS geometry head (ours), scannet1500.
# Trained in stage 2 as base/scannet_train says.
#   python train.py experiment=scannet_ihls data.root=TRAIN_ROOT data.index=INDEX loftr_weights=CKPT
#   python eval.py experiment=scannet_ihls data.root=TEST_ROOT data.index=INDEX loftr_weights=CKPT ckpt=PATH
defaults:
  - base/scannet_train
  # F_0 and M as in the paper: the weighted 8-point, M = model.iterations at evaluation too
  - override /model/start: eight_point
  - override /estimator: learned
# the paper's pipeline at test time and in validation: the head's own start (eight_point)
# and M = model.iterations IHLS steps, no pose step
estimator:
  start: head
  schedule: ${twoview_repeat:ihls,${model.iterations}}
module:
  estimator:
    start: head
    schedule: ${twoview_repeat:ihls,${model.iterations}}
