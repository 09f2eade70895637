# @package _global_
# Paper table row: IHLS geometry head (ours), scannet1500.
# Stage 2 of the schedule (stage=head): the head trains on the matches of the frozen LoFTR
# (loftr_weights: the official indoor checkpoint), 64 epochs at a total batch of 32
# (4 per GPU x 8), Adam lr 1e-4, lambda_rot 10, lambda_epi 1e-3.
#   python train.py experiment=scannet_ihls data.root=TRAIN_ROOT data.index=INDEX loftr_weights=CKPT
#   python eval.py experiment=scannet_ihls data.root=TEST_ROOT data.index=INDEX loftr_weights=CKPT ckpt=PATH
defaults:
  - override /data: scannet
  - override /model: ihls_head
  - override /stage: head
  - override /trainer: ddp
  - override /benchmark: scannet1500
  - override /estimator: learned

loftr_weights: null
matcher:
  config: indoor
  border_removal: 0
  weights: ${loftr_weights}
data:
  batch_size: 4
trainer:
  max_epochs: 64
module:
  lr: 1.0e-4
  epipolar_threshold: 5.0e-4
loss:
  lambda_rot: 10.0
  lambda_epi: 1.0e-3
