# @package _global_
# Paper table row: IHLS end-to-end with LoFTR (ours, e2e), megadepth1500.
# Stage 3 (stage=end2end): matcher and head trained jointly from the stage-1 LoFTR
# (loftr_weights) and the stage-2 head (head_weights: a megadepth_ihls checkpoint), 16 epochs
# at a total batch of 8 (1 per GPU x 8), Adam lr 1e-5, lambda 1.
#   python train.py experiment=megadepth_ihls_e2e data.root=... data.index=... loftr_weights=CKPT head_weights=CKPT
#   python eval.py experiment=megadepth_ihls_e2e data.root=TEST_ROOT data.index=INDEX ckpt=PATH
# At eval the matcher weights come from the end-to-end checkpoint itself (ckpt).
defaults:
  - override /data: megadepth
  - override /model: ihls_head
  - override /stage: end2end
  - override /trainer: ddp
  - override /benchmark: megadepth1500
  - override /estimator: learned

loftr_weights: null
head_weights: null
matcher:
  config: outdoor
  border_removal: 2
  weights: ${twoview_first:${ckpt},${loftr_weights}}
data:
  batch_size: 1
trainer:
  max_epochs: 16
module:
  lr: 1.0e-5
  lambda_match: 1.0
  head_weights: ${head_weights}
  epipolar_threshold: 1.0e-4
loss:
  lambda_rot: 10.0
  lambda_epi: 1.0e-3
