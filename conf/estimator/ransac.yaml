# LoFTR protocol: K-normalised points, 0.5 px / mean focal, prob 0.99999
_target_: twoview.estimators.build
name: ransac
threshold_px: 0.5
prob: 0.99999
