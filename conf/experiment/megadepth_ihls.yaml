# @package _global_
# Paper table row: IHLS geometry head (ours), megadepth1500.
# Stage 2 of the schedule (stage=head): the head trains on the matches of the frozen LoFTR
# (loftr_weights: the official outdoor checkpoint), 48 epochs at a total batch of 16
# (2 per GPU x 8), Adam lr 1e-4, lambda_rot 10, lambda_epi 1e-3.
#   python train.py experiment=megadepth_ihls data.root=TRAIN_ROOT data.index=INDEX loftr_weights=CKPT
#   python eval.py experiment=megadepth_ihls data.root=TEST_ROOT data.index=INDEX loftr_weights=CKPT ckpt=PATH
defaults:
  - override /data: megadepth
  - override /model: ihls_head
  - override /stage: head
  - override /trainer: ddp
  - override /benchmark: megadepth1500
  - override /estimator: learned

loftr_weights: null
matcher:
  config: outdoor
  border_removal: 2
  weights: ${loftr_weights}
data:
  batch_size: 2
trainer:
  max_epochs: 48
module:
  lr: 1.0e-4
  epipolar_threshold: 1.0e-4
loss:
  lambda_rot: 10.0
  lambda_epi: 1.0e-3
