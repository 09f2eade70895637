# @package _global_
# Paper table row: RANSAC (OpenCV, LoFTR protocol) on LoFTR matches, scannet1500 (640x480).
# Nothing to train: python eval.py experiment=scannet_ransac data.root=PATH data.index=PATH
# (train.py on it evaluates the same row). loftr_weights: the official indoor checkpoint.
defaults:
  - override /benchmark: scannet1500
  - override /estimator: ransac
  - override /matcher: loftr
  - override /data: paths

trainable: false
loftr_weights: null
matcher:
  config: indoor
  border_removal: 0
  weights: ${loftr_weights}
# LoFTR protocol: K-normalised points, 0.5 px / mean focal, prob 0.99999
estimator:
  threshold_px: 0.5
  prob: 0.99999
final_eval:
  benchmarks: [scannet1500]
  estimators: [ransac]
  max_pairs: null
