# LoFTR's matching loss: coarse focal loss (alpha 0.25, gamma 2) + fine l2 weighted by 1/std
_target_: twoview.models.matchers.LoFTRLoss
coarse_weight: 1.0
fine_weight: 1.0
focal_alpha: 0.25
focal_gamma: 2.0
pos_weight: 1.0
neg_weight: 1.0
fine_correct_thr: 1.0
