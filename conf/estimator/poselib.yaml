# PoseLib 2.0.5: 5-point LO-RANSAC + Cauchy-robust Sampson refinement, pixels with both K.
# threshold_px = PoseLib's max_epipolar_error, chosen on the validation stream by
#   python scripts/sweep_threshold.py --estimator poselib --values 0.25,0.5,0.75,1,1.5,2,3,4 --split val --preset synthetic_hard --num-pairs 200 --out conf/protocol/poselib.json
# seed fixes PoseLib's RANSAC sampler, so runs are reproducible.
_target_: twoview.estimators.build
name: poselib
threshold_px: 2.0
max_iterations: 100000
min_iterations: 1000
success_prob: 0.9999
seed: 0
refine_iterations: 100
