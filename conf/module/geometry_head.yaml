_target_: twoview.lit.GeometryHeadModule
_recursive_: false
model: ${model}
loss: ${loss}
lr: 1.0e-4
weight_decay: 0.0
warmup_steps: 0
inlier_threshold: 0.5
