# @package _global_
# The default job (python train.py): the geometry head on embedded synthetic data, sized
# for a 2-core CPU (~5 min of training). Shorter and hotter than the paper's schedule:
# lr 1e-3 instead of 1e-4, and the auxiliary inlier BCE switched on (lambda_cls, not in
# the paper) so the weights learn within a few hundred steps. Validation and test run
# M = 8 refinement steps instead of the 2 of training (model.eval_iterations; g_ref is
# shared across steps, so it is the same model unrolled further): on the same checkpoint,
# synthetic_hard AUC@5 39.3 -> 45.4 and synthetic_easy 84.9 -> 85.7.
# F_0 comes from the gamma_0-guided hypothesize-and-verify start (model.init, not the
# paper's weighted 8-point on all matches): 128 hypotheses per pair in training, 4096 at
# test. It is what lets the head reject the consistent wrong clusters of synthetic_hard
# (moving objects, repeated texture); model.init=null gives the paper's start.
# Validation and test poses get the module's pose polish (module.polish_iterations: 10
# Levenberg-Marquardt steps on the gamma_M-weighted, Cauchy-robust pixel Sampson error):
# synthetic_hard AUC@5 76.1 -> 80.5, synthetic_easy 86.2 -> 91.1 on 500 pairs.
defaults:
  - override /trainer: cpu
  - override /data: synthetic

trainer:
  max_epochs: 4
module:
  lr: 1.0e-3
loss:
  lambda_cls: 1.0
solver:
  tol: 1.0e-6
model:
  eval_iterations: 8
  init:
    _target_: twoview.models.GuidedHypothesisInit
    num_hypotheses: 128
    eval_num_hypotheses: 4096
    threshold_px: 3.0
    score_points: 512
    refine_steps: 5
    guidance: 3.0
    weighted_score: false
