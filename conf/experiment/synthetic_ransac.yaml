# @package _global_
# CPU twin of the ransac rows (megadepth_ransac, scannet_ransac): ransac on the embedded
# synthetic_hard split, at the paper rows' (LoFTR's) 0.5 px rather than the validation
# choice of conf/estimator/ransac.yaml. Nothing to train: train.py evaluates it (like eval.py).
#   python eval.py experiment=synthetic_ransac
defaults:
  - override /benchmark: synthetic_hard
  - override /estimator: ransac

trainable: false
final_eval:
  benchmarks: [synthetic_hard]
  estimators: [ransac]
estimator:
  threshold_px: 0.5
