# @package _global_
# Paper table row: RANSAC (OpenCV, LoFTR protocol) on LoFTR matches, megadepth1500 (longer side 840, padded).
# Nothing to train: python eval.py experiment=megadepth_ransac data.root=PATH data.index=PATH
# (train.py on it evaluates the same row). loftr_weights: the official outdoor checkpoint.
defaults:
  - override /benchmark: megadepth1500
  - override /estimator: ransac
  - override /matcher: loftr
  - override /data: paths

trainable: false
loftr_weights: null
matcher:
  config: outdoor
  border_removal: 2
  weights: ${loftr_weights}
# LoFTR protocol: K-normalised points, 0.5 px / mean focal, prob 0.99999
estimator:
  threshold_px: 0.5
  prob: 0.99999
final_eval:
  benchmarks: [megadepth1500]
  estimators: [ransac]
  max_pairs: null
