# plain normalised 8-point
_target_: twoview.estimators.build
name: lsq
