# SupeRANSAC (pysuperansac 1.0, the optional extra: pip install -e ".[superansac]"):
# estimateEssentialMatrix on pixels with both K, MAGSAC++ scoring, PROSAC on the matches sorted
# by tau[:, 0] (uniform sampling without tau), NestedRANSAC local optimisation, then
# cv2.recoverPose on its inliers. Not seedable: its sampler is seeded from std::random_device.
# threshold_px (SupeRANSAC's inlier_threshold, pixels) is chosen on the validation stream by
#   python scripts/sweep_threshold.py --estimator superansac --values 0.5,1,2,3 --split val --preset synthetic_hard --num-pairs 200 --out conf/protocol/superansac.json
_target_: twoview.estimators.build
name: superansac
threshold_px: 3.0
min_iterations: 50
max_iterations: 1000
confidence: 0.99
prosac: true
