# @package _global_
# Non-trainable row (not in the paper): PoseLib's LO-RANSAC on LoFTR matches, megadepth1500, at
# its validation-chosen threshold (conf/estimator/poselib.yaml).
# Nothing to train: python eval.py experiment=megadepth_poselib data.root=PATH data.index=PATH
defaults:
  - base/megadepth
  - override /estimator: poselib
  - override /data: paths

trainable: false
final_eval:
  benchmarks: [megadepth1500]
  estimators: [poselib]
  max_pairs: null
