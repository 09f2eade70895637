# MAGSAC++ (cv2.USAC_MAGSAC) on K-normalised points
_target_: twoview.estimators.build
name: magsac
