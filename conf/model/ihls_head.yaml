# GeometryHead: g_init -> F_0 -> M x (r_epi -> g_ref -> IHLS)
defaults:
  # F_0: model/init=guided (gamma_0-guided hypothesize-and-verify) or none (the paper's
  # weighted 8-point on all matches)
  - init: guided
  - _self_

_target_: twoview.models.GeometryHead
iterations: 2
# refinement steps at validation/test (shared g_ref weights, the same model unrolled
# further); null = iterations
eval_iterations: 8
mode: fundamental
use_tau: true
g_init:
  _target_: twoview.models.WeightNet
  in_channels: 8
  widths: [128, 128, 128, 128]
g_ref:
  _target_: twoview.models.WeightNet
  in_channels: 10
  widths: [128, 128, 128, 128]
solver: ${solver}
