# classic IHLS, no network, started from MAGSAC++'s F (init: magsac).
# magsac_threshold_px (the start's findFundamentalMat threshold, pixels) is chosen on the
# validation stream by
#   python scripts/sweep_threshold.py --estimator ihls --param magsac_threshold_px --values 0.25,0.5,0.75,1,1.5,2,3,4 --split val --preset synthetic_hard --num-pairs 200 --out conf/protocol/ihls.json
_target_: twoview.estimators.build
name: ihls
p: 0.5
eps: 1.0e-6
magsac_threshold_px: 0.75
