# @package _global_
# CPU twin of the magsac rows (megadepth_magsac, scannet_magsac): magsac on the embedded
# synthetic_hard split. Nothing to train: train.py evaluates it (like eval.py).
#   python eval.py experiment=synthetic_magsac
defaults:
  - override /benchmark: synthetic_hard
  - override /estimator: magsac

trainable: false
final_eval:
  benchmarks: [synthetic_hard]
  estimators: [magsac]
# the paper's sigma bound, 5 px
estimator:
  threshold_px: 5.0
