"""Evaluation metrics: relative-pose AUC (LoFTR / SuperGlue protocol)."""

from twoview.metrics.pose_auc import PoseAUC, hash_pair_ids, pose_auc, pose_error

__all__ = ["PoseAUC", "hash_pair_ids", "pose_auc", "pose_error"]
