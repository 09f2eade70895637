# a trained DFE head: python eval.py estimator=dfe ckpt=PATH
_target_: twoview.estimators.build
name: dfe
ckpt: ${ckpt}
