# L_twg = L_pose (angle t + lambda_rot * angle R) + lambda_epi * Sampson on GT matches
_target_: twoview.losses.TwoViewLoss
lambda_rot: 10.0
lambda_epi: 1.0e-3
