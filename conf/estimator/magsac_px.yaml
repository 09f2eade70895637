# MAGSAC++ (cv2.USAC_MAGSAC) on pixel points, with K passed in
_target_: twoview.estimators.build
name: magsac_px
