"""twoview.metrics: the epipolar precision of matches and the pose errors of a head's output."""

from __future__ import annotations

import pytest
import torch

from twoview.data import SyntheticTwoView, collate_pairs
from twoview.metrics import epipolar_errors, final_pose_errors, match_precision


@pytest.fixture(scope="module")
def batch() -> dict:
    ds = SyntheticTwoView("synthetic_easy", seed=0, num_pairs=2, num_matches=(96, 160))
    return collate_pairs([ds[i] for i in range(2)])


def test_epipolar_errors_separate_inliers_from_outliers(batch: dict) -> None:
    err = epipolar_errors(batch["x0_gt"], batch["x1_gt"], batch)
    assert err.dtype == torch.float64 and err.shape == batch["x0_gt"].shape[:2]
    assert float(err.max()) < 1e-9  # exact GT correspondences
    mask = batch["mask"]
    err = epipolar_errors(batch["x0"], batch["x1"], batch)
    inl, out = mask & batch["is_inlier"], mask & ~batch["is_inlier"]
    assert float(err[inl].median()) < 1e-2 * float(err[out].median())


def test_match_precision_counts_only_valid_matches(batch: dict) -> None:
    x0, x1 = batch["x0_gt"], batch["x1_gt"]
    mask = torch.ones(x0.shape[:2], dtype=torch.bool)
    mask[1, 10:] = False
    shifted = x1.clone()
    shifted[0, :16] += 40.0  # 16 of pair 0's 64 matches move far off their epipolar line
    precision, counts = match_precision(x0, shifted, mask, batch, threshold=5e-4)
    assert counts.tolist() == [64, 10]
    assert precision.tolist() == pytest.approx([48 / 64, 1.0])
    precision, counts = match_precision(x0, x1, torch.zeros_like(mask), batch, 5e-4)
    assert precision.tolist() == [0.0, 0.0] and counts.tolist() == [0, 0]


def test_final_pose_errors_of_the_gt_and_the_failures(batch: dict) -> None:
    matches = {"x0": batch["x0_gt"], "x1": batch["x1_gt"],
               "mask": torch.ones(batch["x0_gt"].shape[:2], dtype=torch.bool)}
    weights = torch.ones(matches["mask"].shape, dtype=torch.float64)
    F = batch["F_gt"].double().clone()
    out = {"F": [F], "weights": [weights]}
    err_R, err_t = final_pose_errors(out, matches, batch, inlier_threshold=0.5)
    assert err_R.shape == err_t.shape == (2,)
    assert float(err_R.max()) < 0.05 and float(err_t.max()) < 0.05  # F_gt is float32
    F_bad = F.clone()
    F_bad[1, 0, 0] = float("nan")
    err_R, err_t = final_pose_errors({"F": [F_bad], "weights": [weights]}, matches, batch, 0.5)
    assert torch.isfinite(err_R[0]) and torch.isinf(err_R[1]) and torch.isinf(err_t[1])
    err_R, _ = final_pose_errors(out, matches, batch, 0.5, min_matches=65)
    assert torch.isinf(err_R).all()
