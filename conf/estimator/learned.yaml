# a trained GeometryHead: python eval.py estimator=learned ckpt=PATH
_target_: twoview.estimators.build
name: learned
ckpt: ${ckpt}
# test-time knobs (no retraining): null = the checkpoint's own setting
# refinement steps M of the head in eval mode (shared g_ref, any M >= 0)
eval_iterations: null
# hypotheses of the guided start in eval mode, and the matches that score them
num_hypotheses: null
score_points: null
# pose polish (weighted, Cauchy-robust LM on the pixel Sampson error); null = the
# checkpoint's module setting (10 steps, 1 px); estimator.polish_iterations=0 turns it off
polish_iterations: null
polish_kernel_px: null
