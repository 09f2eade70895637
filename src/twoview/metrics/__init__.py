"""Evaluation metrics: relative-pose AUC (LoFTR / SuperGlue protocol), the epipolar precision
of matches, and AUROC."""

from twoview.metrics.auroc import binary_auroc, channel_auroc
from twoview.metrics.epipolar import epipolar_errors, gt_sampson_px, match_precision
from twoview.metrics.pose_auc import PoseAUC, hash_pair_ids, pose_auc, pose_error

__all__ = ["PoseAUC", "binary_auroc", "channel_auroc", "epipolar_errors", "gt_sampson_px",
           "hash_pair_ids", "match_precision", "pose_auc", "pose_error"]
