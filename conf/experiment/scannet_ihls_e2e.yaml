# @package _global_
# Paper table row: IHLS end-to-end with LoFTR (ours, e2e), scannet1500.
# Stage 3 (stage=end2end): matcher and head trained jointly from the stage-1 LoFTR
# (loftr_weights) and the stage-2 head (head_weights: a scannet_ihls checkpoint), 16 epochs
# at a total batch of 16 (2 per GPU x 8), Adam lr 1e-5, lambda 1.
#   python train.py experiment=scannet_ihls_e2e data.root=... data.index=... loftr_weights=CKPT head_weights=CKPT
#   python eval.py experiment=scannet_ihls_e2e data.root=TEST_ROOT data.index=INDEX ckpt=PATH
# At eval the matcher weights come from the end-to-end checkpoint itself (ckpt).
defaults:
  - base/scannet_train
  - override /stage: end2end
  # F_0 and M as in the paper: the weighted 8-point, M = model.iterations at evaluation too
  - override /model/start: eight_point
  - override /estimator: learned

head_weights: null
matcher:
  weights: ${twoview_first:${ckpt},${loftr_weights}}
data:
  batch_size: 2
trainer:
  max_epochs: 16
module:
  estimator:
    start: head
    schedule: ${twoview_repeat:ihls,${model.iterations}}
  lr: 1.0e-5
  lambda_match: 1.0
  head_weights: ${head_weights}
# the paper's pipeline at test time and in validation: the head's own start (eight_point)
# and M = model.iterations IHLS steps, no pose step
estimator:
  start: head
  schedule: ${twoview_repeat:ihls,${model.iterations}}
