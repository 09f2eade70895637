# @package _global_
# Stage 1 of the paper's schedule: LoFTR (indoor) from scratch on scannet with L_match, the
# LoFTR recipe: AdamW lr 6e-3 at a total batch of 64, weight decay 0.1, 30 epochs
# (lr_scaling rescales lr to the actual total batch).
#   python train.py experiment=scannet_matcher data.root=TRAIN_ROOT data.index=INDEX
defaults:
  - override /data: scannet
  - override /stage: matcher
  - override /trainer: ddp

matcher:
  config: indoor
  border_removal: 0
data:
  batch_size: 1
trainer:
  max_epochs: 30
module:
  lr: 6.0e-3
  optimizer: adamw
  weight_decay: 0.1
  warmup_steps: 4800
  epipolar_threshold: 5.0e-4
lr_scaling:
  enabled: true
  base_batch: 64
