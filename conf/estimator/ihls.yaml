# classic IHLS, no network
_target_: twoview.estimators.build
name: ihls
p: 0.5
eps: 1.0e-6
