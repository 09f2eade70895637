# @package _global_
# A longer CPU run of the default job, aimed at synthetic_hard (capped by trainer.max_time):
#   python train.py experiment=synthetic_long
# Versus the default job: 8 epochs instead of 4, M = 3 refinement steps in training, a
# stronger auxiliary inlier BCE (lambda_cls 3) and a
# 50-step lr warm-up. F_0 comes from the default job's guided start (model/start=guided);
# model/start=eight_point gives the paper's weighted 8-point.
trainer:
  max_epochs: 8
  max_time: "00:00:24:00"
module:
  warmup_steps: 50
loss:
  lambda_cls: 3.0
model:
  iterations: 3
