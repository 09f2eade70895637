# @package _global_
# Paper table row: RANSAC (OpenCV, LoFTR protocol) on LoFTR matches, megadepth1500.
# Nothing to train: python eval.py experiment=megadepth_ransac data.root=PATH data.index=PATH
# (train.py on it evaluates the same row). loftr_weights: the official outdoor checkpoint.
defaults:
  - base/megadepth
  - override /estimator: ransac
  - override /data: paths

trainable: false
# LoFTR protocol: K-normalised points, 0.5 px / mean focal, prob 0.99999
estimator:
  threshold_px: 0.5
  prob: 0.99999
final_eval:
  benchmarks: [megadepth1500]
  estimators: [ransac]
  max_pairs: null
