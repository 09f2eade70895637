# @package _global_
# Stage 1 of the paper's schedule: LoFTR (indoor) from scratch on scannet with L_match, the
# LoFTR recipe: AdamW lr 6e-3 at a total batch of 64, weight decay 0.1, 30 epochs
# (lr_scaling rescales lr to the actual total batch).
#   python train.py experiment=scannet_matcher data.root=TRAIN_ROOT data.index=INDEX
defaults:
  - base/scannet_train
  - override /stage: matcher

data:
  batch_size: 1
trainer:
  max_epochs: 30
module:
  lr: 6.0e-3
  optimizer: adamw
  weight_decay: 0.1
  warmup_steps: 4800
lr_scaling:
  enabled: true
  base_batch: 64
