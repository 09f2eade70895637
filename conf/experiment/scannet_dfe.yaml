# @package _global_
# Paper table row: DFE (Ranftl & Koltun), same setup as ours, scannet1500.
# Trained in stage 2 as base/scannet_train says.
#   python train.py experiment=scannet_dfe data.root=TRAIN_ROOT data.index=INDEX loftr_weights=CKPT
#   python eval.py experiment=scannet_dfe data.root=TEST_ROOT data.index=INDEX loftr_weights=CKPT ckpt=PATH
defaults:
  - base/scannet_train
  - override /model: dfe
  - override /estimator: dfe
