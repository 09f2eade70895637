# L_twg = L_pose (angle t + lambda_rot * angle R) + lambda_epi * Sampson on GT matches
_target_: twoview.losses.TwoViewLoss
lambda_rot: 10.0
lambda_epi: 1.0e-3
epi_clamp: 50.0
# auxiliary inlier BCE on the weights (not in the paper, whose rows set 0 = off); it lets
# the weights learn within a short CPU run
lambda_cls: 1.0
cls_threshold_px: 3.0
