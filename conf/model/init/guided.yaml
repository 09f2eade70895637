# F_0 from a gamma_0-guided hypothesize-and-verify start, then a weighted 8-point on its
# consensus set: 128 hypotheses per pair in training, 4096 at validation and test.
_target_: twoview.models.GuidedHypothesisInit
num_hypotheses: 128
eval_num_hypotheses: 4096
threshold_px: 3.0
score_points: 512
refine_steps: 5
guidance: 3.0
weighted_score: false
