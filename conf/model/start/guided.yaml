# F_0 from a gamma_0-guided hypothesize-and-verify search, then a weighted 8-point fit on its
# consensus set: 128 hypotheses per pair in training, 4096 at validation and test.
_target_: twoview.models.GuidedStart
num_hypotheses: 128
eval_num_hypotheses: 4096
threshold_px: 3.0
score_points: 512
refine_steps: 5
seed: 0
guidance: 3.0
weighted_score: false
