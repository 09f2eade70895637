# LoFTR trained from scratch with L_match (stage=matcher)
_target_: twoview.lit.MatcherModule
_recursive_: false
matcher: ${matcher}
loss: ${match_loss}
# LoFTR: AdamW 6e-3 at a total batch of 64 (scaled linearly with the batch), wd 0.1
lr: 6.0e-3
optimizer: adamw
weight_decay: 0.1
warmup_steps: 0
epipolar_threshold: 5.0e-4
depth_tol: 0.2
