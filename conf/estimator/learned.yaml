# a trained GeometryHead: python eval.py estimator=learned ckpt=PATH
# Per pair: g_init and the start once, then each schedule step re-weights the matches with
# g_ref from the current estimate and fits (ihls: F by IHLS; pose: the weighted, robust LM
# polish of the pose). The paper's pipeline: start=eight_point, schedule=[ihls, ihls].
# Every value equals LearnedEstimator's default. The schedule was chosen on the validation
# stream, never on a benchmark, with the default job's three seeds as CKPT_0..2: the fastest
# schedule whose mean AUC@5 over them is within 0.3 of the previous pipeline's on the same
# pairs and checkpoints (86.46; record conf/protocol/learned_schedule.json):
# python scripts/sweep_threshold.py --estimator learned --ckpt CKPT_0 --ckpt CKPT_1 --ckpt CKPT_2 --batch-size 32 --split val --preset synthetic_hard --num-pairs 500 --reference 86.46 --tolerance 0.3 --grid "schedule=[],[pose],[pose+pose],[pose+pose+pose],[pose+pose+pose+pose],[pose+pose+pose+pose+pose+pose],[ihls+pose],[ihls+pose+pose+pose],[ihls+pose+pose+pose+pose],[ihls+pose+pose+pose+pose+pose],[ihls+ihls+pose+pose+pose]" --out conf/protocol/learned_schedule.json
_target_: twoview.estimators.build
name: learned
ckpt: ${ckpt}
# F_0: poselib (PoseLib's calibrated LO-RANSAC in the PROSAC order of gamma_0; its settings
# are conf/model/start/poselib.yaml's), guided, eight_point, or head (the checkpoint's own)
start: poselib
schedule: [ihls, pose, pose, pose, pose]
# weight above which a match votes in the cheirality check of an F's pose
inlier_threshold: 0.5
# Levenberg-Marquardt iterations of each pose step, and its Cauchy scale in pixels
polish_iterations: 10
polish_kernel_px: 1.0
# keep the start's pose where it beats the learned one on all matches by the MSAC score
# truncated at guard_px pixels (null: off). 2 px, chosen on validation with real matcher
# output: 140 rendered_lg_hard val pairs (ALIKED + LightGlue), where it recovers the start's
# level, and 300 synthetic_hard val pairs, where it is neutral (docs/sweeps/learned_guard.md)
guard_px: 2.0
