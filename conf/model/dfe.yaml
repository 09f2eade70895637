# DFE (Ranftl & Koltun 2018): softmax weights + weighted 8-point, 5 re-weighting steps
# after F_0 (6 estimates), trained with backprop through time by GeometryHeadModule.
_target_: twoview.models.baselines.DFEHead
iterations: 5
residual_clamp: 25.0
use_tau: true
g_init:
  _target_: twoview.models.WeightNet
  in_channels: 8
  widths: [128, 128, 128, 128]
g_ref:
  _target_: twoview.models.WeightNet
  in_channels: 10
  widths: [128, 128, 128, 128]
