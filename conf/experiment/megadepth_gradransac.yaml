# @package _global_
# Paper table row: CLNet + nabla-RANSAC, same setup as ours, megadepth1500.
# Trained in stage 2 as base/megadepth_train says.
#   python train.py experiment=megadepth_gradransac data.root=TRAIN_ROOT data.index=INDEX loftr_weights=CKPT
#   python eval.py experiment=megadepth_gradransac data.root=TEST_ROOT data.index=INDEX loftr_weights=CKPT ckpt=PATH
defaults:
  - base/megadepth_train
  - override /model: gradransac
  - override /estimator: gradransac
