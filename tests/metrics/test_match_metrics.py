"""twoview.metrics: the epipolar precision of matches."""

from __future__ import annotations

import kornia.geometry.epipolar as KE
import pytest
import torch

from twoview.data import SyntheticTwoView, collate_pairs
from twoview.metrics import epipolar_errors, gt_sampson_px, match_precision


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


def test_gt_sampson_px_is_kornias_sampson_distance_to_the_gt_fundamental(batch: dict) -> None:
    x0, x1, mask = batch["x0"], batch["x1"], batch["mask"]
    dist = gt_sampson_px(x0, x1, batch)
    assert dist.dtype == torch.float64 and dist.shape == x0.shape[:2]
    T = batch["T_0to1"].double()
    E = KE.essential_from_Rt(torch.eye(3, dtype=torch.float64).expand(len(T), 3, 3),
                             torch.zeros(len(T), 3, 1, dtype=torch.float64),
                             T[:, :3, :3], T[:, :3, 3:])
    F = KE.fundamental_from_essential(E, batch["K0"].double(), batch["K1"].double())
    ref = KE.sampson_epipolar_distance(x0.double(), x1.double(), F, squared=False, eps=0.0)
    assert torch.allclose(dist[mask], ref[mask], rtol=1e-6, atol=1e-9)
    # float32 GT correspondences: exact up to rounding
    assert float(gt_sampson_px(batch["x0_gt"], batch["x1_gt"], batch).max()) < 1e-3
