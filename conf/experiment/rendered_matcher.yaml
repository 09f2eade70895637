# @package _global_
# CPU variant of stage=matcher: LoFTR from scratch on rendered rooms (120x160).
#   python train.py experiment=rendered_matcher
defaults:
  - override /data: rendered
  - override /stage: matcher
  - override /trainer: cpu

matcher:
  config: outdoor
  border_removal: 2
# 120x160 images keep CPU steps short
data:
  train:
    image_size: [120, 160]
  val:
    image_size: [120, 160]
trainer:
  max_epochs: 1
  limit_train_batches: 50
module:
  # 6e-3 at batch 64 in LoFTR, scaled to the batch of 2 here
  lr: 2.0e-4
  warmup_steps: 10
  epipolar_threshold: 5.0e-4
