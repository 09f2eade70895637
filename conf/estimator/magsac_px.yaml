# MAGSAC++ (cv2.USAC_MAGSAC) on pixel points, with K passed in.
# threshold_px (MAGSAC++'s sigma bound, pixels) is chosen on the validation stream by
#   python scripts/sweep_threshold.py --estimator magsac_px --values 0.25,0.5,0.75,1,1.5,2,3,4 --split val --preset synthetic_hard --num-pairs 200 --out conf/protocol/magsac_px.json
_target_: twoview.estimators.build
name: magsac_px
threshold_px: 0.75
