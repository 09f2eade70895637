# @package _global_
# Paper table row: IHLS geometry head (ours), megadepth1500.
# Trained in stage 2 as base/megadepth_train says.
#   python train.py experiment=megadepth_ihls data.root=TRAIN_ROOT data.index=INDEX loftr_weights=CKPT
#   python eval.py experiment=megadepth_ihls data.root=TEST_ROOT data.index=INDEX loftr_weights=CKPT ckpt=PATH
defaults:
  - base/megadepth_train
  # F_0 and M as in the paper: the weighted 8-point, M = iterations at evaluation too
  - override /model/start: eight_point
  - override /estimator: learned

model:
  eval_iterations: null
