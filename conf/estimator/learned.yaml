# a trained GeometryHead: python eval.py estimator=learned ckpt=PATH
_target_: twoview.estimators.build
name: learned
ckpt: ${ckpt}
# Test-time knobs (no retraining); null = the checkpoint's own setting. Each was chosen on
# the validation stream, never on a benchmark, with the default job's checkpoint as CKPT
# (records in conf/protocol/learned_*.json; rule: highest AUC@5, and for the last three the
# fastest within 0.25 AUC@5 of the best; the last two, on 500 pairs with the checkpoint of
# aecd7c8, also re-chose start_max_iterations, eval_iterations and polish_iterations):
#   python scripts/sweep_threshold.py --estimator learned --ckpt CKPT --batch-size 32 \
#     --split val --preset synthetic_hard --num-pairs 200 \
#     --grid "start=poselib;polish_from=final,start;start_max_iterations=100,300,1000,10000"
#   ... --grid "start=poselib;polish_from=start;start_max_iterations=300;eval_iterations=1,2"
#   ... --grid "start=poselib;polish_from=start;start_max_iterations=300;start_threshold_px=1.5,3"
#   ... --num-pairs 500 --tolerance 0.25 --grid "start=poselib;polish_from=start;start_max_iterations=300,1000;eval_iterations=1,2;start_min_weight=0,0.5,0.6,0.7,0.8;polish_iterations=5,10"
#   ... --num-pairs 500 --tolerance 0.25 --grid "reweight_passes=0,1,2,3,4,6;polish_iterations=5,10"
# F_0: "poselib" (PoseLib's calibrated LO-RANSAC, PROSAC-ordered by gamma_0) or "head" (the
# checkpoint's own start, e.g. the guided 8-point search)
start: poselib
start_threshold_px: 2.0
start_max_iterations: 300
# that start searches only the matches with gamma_0 above this (at least the best 32)
start_min_weight: 0.5
# "start": polish the start's pose with the final weights gamma_M; "final": polish F_M's pose
polish_from: start
# refinement steps M of the head in eval mode (shared g_ref, any M >= 0)
eval_iterations: 2
# hypotheses of the guided start (start=head) in eval mode, and the matches that score them
num_hypotheses: null
score_points: null
# pose polish (weighted, Cauchy-robust LM on the pixel Sampson error); null = the
# checkpoint's module setting (10 steps, 1 px); estimator.polish_iterations=0 turns it off
polish_iterations: 10
polish_kernel_px: null
# after the polish, this many times: g_ref re-weights the matches from the polished pose's
# residuals and the polish runs again with those weights (0: off)
reweight_passes: 3
