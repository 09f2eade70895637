# GeometryHead: g_init -> F_0 -> M x (r_epi -> g_ref -> IHLS)
defaults:
  # F_0: model/start=guided (gamma_0-guided hypothesize-and-verify), poselib (PoseLib's
  # calibrated PROSAC by gamma_0) or eight_point (the paper's weighted 8-point on all matches)
  - start: guided
  - _self_

_target_: twoview.models.GeometryHead
iterations: 2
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
