# GeometryHead: g_init -> weighted 8-point F_0 -> M x (r_epi -> g_ref -> IHLS)
_target_: twoview.models.GeometryHead
iterations: 2
# refinement steps at validation/test (shared g_ref weights); null = iterations
eval_iterations: null
mode: fundamental
use_tau: true
# F_0: null = the paper's weighted 8-point on all matches; a twoview.models.GuidedHypothesisInit
# = gamma_0-guided hypothesize-and-verify, then a weighted 8-point on its consensus set
init: null
g_init:
  _target_: twoview.models.WeightNet
  in_channels: 8
  widths: [128, 128, 128, 128]
g_ref:
  _target_: twoview.models.WeightNet
  in_channels: 10
  widths: [128, 128, 128, 128]
solver: ${solver}
