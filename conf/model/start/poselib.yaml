# F_0 from PoseLib's calibrated 5-point LO-RANSAC on the matches in the PROSAC order of
# gamma_0 (the learned estimator's default start). Not differentiable: in training g_init
# learns through g_ref's gamma input and the inlier loss only. The threshold, the iteration
# cap and min_weight were chosen on the validation stream (records in docs/sweeps/learned_*).
_target_: twoview.models.PoseLibStart
threshold_px: 2.0
max_iterations: 300
min_iterations: 100
min_weight: 0.5
min_candidates: 32
refine_iterations: 100
seed: 0
