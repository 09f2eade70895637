# @package _global_
# CPU twin of the poselib rows (megadepth_poselib, scannet_poselib): PoseLib's LO-RANSAC on
# the embedded synthetic_hard split, at its validation-chosen threshold.
#   python eval.py experiment=synthetic_poselib
defaults:
  - override /benchmark: synthetic_hard
  - override /estimator: poselib

trainable: false
final_eval:
  benchmarks: [synthetic_hard]
  estimators: [poselib]
