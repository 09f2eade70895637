# The geometry head on precomputed matches. lr 1e-3 (the paper's stage 2 uses 1e-4, see the
# megadepth/scannet rows) so the head learns within a few hundred CPU steps.
_target_: twoview.lit.GeometryHeadModule
_recursive_: false
model: ${model}
loss: ${loss}
lr: 1.0e-3
weight_decay: 0.0
warmup_steps: 0
# validation scores the deployed estimator (conf/estimator/learned.yaml's defaults for the
# IHLS head); a dict of its knobs overrides them, e.g. {schedule: [ihls, ihls]}
estimator: null
