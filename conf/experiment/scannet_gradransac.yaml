# @package _global_
# Paper table row: CLNet + nabla-RANSAC, same setup as ours, scannet1500.
# Trained in stage 2 as base/scannet_train says.
#   python train.py experiment=scannet_gradransac data.root=TRAIN_ROOT data.index=INDEX loftr_weights=CKPT
#   python eval.py experiment=scannet_gradransac data.root=TEST_ROOT data.index=INDEX loftr_weights=CKPT ckpt=PATH
defaults:
  - base/scannet_train
  - override /model: gradransac
  - override /estimator: gradransac
