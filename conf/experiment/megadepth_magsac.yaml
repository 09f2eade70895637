# @package _global_
# Paper table row: MAGSAC++ (cv2.USAC_MAGSAC), sigma 5 on LoFTR matches, megadepth1500.
# Nothing to train: python eval.py experiment=megadepth_magsac data.root=PATH data.index=PATH
# (train.py on it evaluates the same row). loftr_weights: the official outdoor checkpoint.
defaults:
  - base/megadepth
  - override /estimator: magsac
  - override /data: paths

trainable: false
# MAGSAC++ with the paper's sigma bound raised from 1 to 5 px
estimator:
  threshold_px: 5.0
final_eval:
  benchmarks: [megadepth1500]
  estimators: [magsac]
  max_pairs: null
