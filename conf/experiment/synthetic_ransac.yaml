# @package _global_
# CPU twin of the ransac rows (megadepth_ransac, scannet_ransac): ransac on the embedded
# synthetic_hard split. Nothing to train: train.py evaluates it (like eval.py).
#   python eval.py experiment=synthetic_ransac
defaults:
  - override /benchmark: synthetic_hard
  - override /estimator: ransac

trainable: false
final_eval:
  benchmarks: [synthetic_hard]
  estimators: [ransac]
