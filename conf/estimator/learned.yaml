# a trained GeometryHead: python eval.py estimator=learned ckpt=PATH
_target_: twoview.estimators.build
name: learned
ckpt: ${ckpt}
# pose polish (weighted, Cauchy-robust LM on the pixel Sampson error); null = the
# checkpoint's module setting (10 steps, 1 px); estimator.polish_iterations=0 turns it off
polish_iterations: null
polish_kernel_px: null
