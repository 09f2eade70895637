# L_twg as an expectation over the ∇-RANSAC hypotheses, q = softmax(MSAC score / T);
# threshold and temperature follow the model config (they must match the head's).
_target_: twoview.models.baselines.ExpectedTwoViewLoss
inlier_threshold_px: ${model.inlier_threshold_px}
score_temperature: ${model.score_temperature}
lambda_rot: 10.0
lambda_epi: 1.0e-3
epi_clamp: 50.0
lambda_cls: 0.0
cls_threshold_px: 3.0
