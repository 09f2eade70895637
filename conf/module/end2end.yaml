# Matcher + geometry head: L = mean_m L_twg(F_m) + lambda * L_match
# (stage=head: freeze_matcher true; stage=end2end: false)
_target_: twoview.lit.EndToEndModule
_recursive_: false
matcher: ${matcher}
model: ${model}
loss: ${loss}
match_loss: ${match_loss}
lambda_match: 1.0
freeze_matcher: false
lr: 1.0e-5
weight_decay: 0.0
warmup_steps: 0
max_matches: 2048
epipolar_threshold: 5.0e-4
# a LoFTR checkpoint (official, kornia or a MatcherModule/EndToEndModule .ckpt) to start from
matcher_weights: null
# a GeometryHeadModule / EndToEndModule checkpoint whose head.* weights initialise the head
head_weights: null
depth_tol: 0.2
# validation scores the deployed estimator (conf/estimator/learned.yaml's defaults for the
# IHLS head); a dict of its knobs overrides them, e.g. {schedule: [ihls, ihls]}
estimator: null
