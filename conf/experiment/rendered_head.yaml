# @package _global_
# CPU variant of stage=head: the geometry head on the matches of a frozen LoFTR, on rendered
# rooms. Point module.matcher_weights at a rendered_matcher (or official) checkpoint; random
# LoFTR weights otherwise, with a low coarse threshold so matches exist at all.
#   python train.py experiment=rendered_head module.matcher_weights=CKPT
defaults:
  - override /data: rendered
  - override /stage: head
  - override /trainer: cpu
  - override /benchmark: rendered
  - override /estimator: learned
  # the paper's head: weighted 8-point F_0, M = model.iterations at evaluation too
  - override /model/start: eight_point

matcher:
  config: outdoor
  coarse_threshold: 0.02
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
  estimator:
    start: head
    schedule: ${twoview_repeat:ihls,${model.iterations}}
  lr: 1.0e-4
  max_matches: 512
loss:
  lambda_rot: 10.0
  lambda_epi: 1.0e-3
  lambda_cls: 0.0
solver:
  tol: 1.0e-8
# the paper's pipeline at test time and in validation: the head's own start (eight_point)
# and M = model.iterations IHLS steps, no pose step
estimator:
  start: head
  schedule: ${twoview_repeat:ihls,${model.iterations}}
