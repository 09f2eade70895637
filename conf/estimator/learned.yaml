# a trained GeometryHead: python eval.py estimator=learned ckpt=PATH
_target_: twoview.estimators.build
name: learned
ckpt: ${ckpt}
