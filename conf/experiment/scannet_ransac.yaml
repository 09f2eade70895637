# @package _global_
# Paper table row: RANSAC (OpenCV, LoFTR protocol) on LoFTR matches, scannet1500.
# Nothing to train: python eval.py experiment=scannet_ransac data.root=PATH data.index=PATH
# (train.py on it evaluates the same row). loftr_weights: the official indoor checkpoint.
defaults:
  - base/scannet
  - override /estimator: ransac
  - override /data: paths

trainable: false
# LoFTR protocol: K-normalised points, 0.5 px / mean focal, prob 0.99999
estimator:
  threshold_px: 0.5
  prob: 0.99999
final_eval:
  benchmarks: [scannet1500]
  estimators: [ransac]
  max_pairs: null
