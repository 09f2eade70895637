# ∇-RANSAC (Wei et al. 2023): importance net (a WeightNet standing in for CLNet), Gumbel
# top-k sampling of minimal 8-point samples, MSAC scoring; pair with loss=expected_twg.
_target_: twoview.models.baselines.GradRansacHead
num_hypotheses: 64
sample_size: 8
tau: 1.0
inlier_threshold_px: 3.0
score_temperature: 0.05
use_tau: true
scorer:
  _target_: twoview.models.WeightNet
  in_channels: 8
  widths: [128, 128, 128, 128]
