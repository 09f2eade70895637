# a trained GeometryHead: python eval.py estimator=learned ckpt=PATH
_target_: twoview.estimators.build
name: learned
ckpt: ${ckpt}
# test-time knobs (no retraining): null = the checkpoint's own setting. Chosen on the
# validation stream, never on a benchmark (docs/sweeps/learned_val.json, docs/RESULTS.md):
#   python scripts/sweep_threshold.py --estimator learned --ckpt CKPT --batch-size 32 \
#     --split val --preset synthetic_hard --num-pairs 200 \
#     --grid "num_hypotheses=128,512,4096;eval_iterations=0,1,8;polish_iterations=3,10" \
#     --reference "num_hypotheses=4096,eval_iterations=8,polish_iterations=10"
# chose the reference (the default job's 4096 hypotheses, M = 8, 10 polish steps): no
# cheaper combination was as accurate, so these stay null
# refinement steps M of the head in eval mode (shared g_ref, any M >= 0)
eval_iterations: null
# hypotheses of the guided start in eval mode, and the matches that score them
num_hypotheses: null
score_points: null
# pose polish (weighted, Cauchy-robust LM on the pixel Sampson error); null = the
# checkpoint's module setting (10 steps, 1 px); estimator.polish_iterations=0 turns it off
polish_iterations: null
polish_kernel_px: null
