# OpenCV RANSAC for E on K-normalised points (LoFTR's protocol: threshold_px / mean focal,
# prob 0.99999, recoverPose per candidate). threshold_px is chosen on the validation stream by
#   python scripts/sweep_threshold.py --estimator ransac --values 0.25,0.5,0.75,1,1.5,2,3,4 --split val --preset synthetic_hard --num-pairs 200 --out conf/protocol/ransac.json
_target_: twoview.estimators.build
name: ransac
threshold_px: 2.0
prob: 0.99999
