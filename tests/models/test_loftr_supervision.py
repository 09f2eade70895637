"""LoFTR ground truth from depth: coarse mutual-NN cell matches and fine offsets.

Rendered pairs (120 x 160, a 15 x 20 coarse grid); the checks re-derive the geometry in
numpy float64 from the depth maps, independently of :func:`warp_with_depth`.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch
from torch.utils.data import default_collate

from twoview.data import RenderedTwoView
from twoview.models.matchers import coarse_supervision, fine_supervision
from twoview.models.matchers.loftr_supervision import INVALID_WARP_PX

H, W, S = 120, 160, 8
HC, WC = H // S, W // S


def _lift(depth: np.ndarray, K: np.ndarray, xy: np.ndarray) -> np.ndarray:
    """3D points of integer pixels ``xy`` (N, 2) in their camera frame."""
    z = depth[xy[:, 1], xy[:, 0]].astype(np.float64)
    return np.c_[xy, np.ones(len(xy))] @ np.linalg.inv(K).T * z[:, None]


def _project(K: np.ndarray, T: np.ndarray, X: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    Y = X @ T[:3, :3].T + T[:3, 3]
    p = Y @ K.T
    return p[:, :2] / p[:, 2:], Y[:, 2]


def _np(batch: dict, key: str, b: int) -> np.ndarray:
    return batch[key][b].double().numpy()


def _cells(i: np.ndarray, w: int) -> np.ndarray:
    return np.stack([i % w, i // w], 1) * S


def _reference_pairs(batch: dict, b: int, tol: float = 0.2) -> set[tuple[int, int]]:
    """Mutual nearest-neighbour cell matches of pair b, from scratch."""
    d0, d1 = _np(batch, "depth0", b), _np(batch, "depth1", b)
    K0, K1 = _np(batch, "K0", b), _np(batch, "K1", b)
    T01 = _np(batch, "T_0to1", b)
    T10 = np.linalg.inv(T01)

    def nearest(da: np.ndarray, db: np.ndarray, Ka: np.ndarray, Kb: np.ndarray,
                T: np.ndarray) -> np.ndarray:
        xy = _cells(np.arange(HC * WC), WC)
        X = _lift(da, Ka, xy)
        x, z = _project(Kb, T, X)
        out = np.full(len(xy), -1)
        for n in range(len(xy)):
            if da[xy[n, 1], xy[n, 0]] <= 0 or z[n] <= 0:
                continue
            c, r = np.round(x[n]).astype(int)
            if not (0 <= c < W and 0 <= r < H) or db[r, c] <= 0:
                continue
            if abs(db[r, c] - z[n]) >= tol * z[n]:  # occluded or inconsistent
                continue
            cc, rc = np.round(x[n] / S).astype(int)
            if 0 <= cc < WC and 0 <= rc < HC:
                out[n] = rc * WC + cc
        return out

    nn1 = nearest(d0, d1, K0, K1, T01)
    nn0 = nearest(d1, d0, K1, K0, T10)
    return {(i, int(j)) for i, j in enumerate(nn1) if j >= 0 and nn0[j] == i}


def _gt_pairs(spv: dict, b: int) -> set[tuple[int, int]]:
    sel = spv["spv_b_ids"] == b
    return set(zip(spv["spv_i_ids"][sel].tolist(), spv["spv_j_ids"][sel].tolist()))


def test_keys_shapes_dtypes(spv: dict, batch: dict) -> None:
    L = HC * WC
    k = spv["spv_b_ids"].shape[0]
    assert spv["conf_gt"].shape == (2, L, L) and spv["conf_gt"].dtype == torch.bool
    for key in ("spv_b_ids", "spv_i_ids", "spv_j_ids"):
        assert spv[key].shape == (k,) and spv[key].dtype == torch.int64
    assert spv["w_pt0_i"].shape == (2, L, 2) and spv["pt1_i"].shape == (2, L, 2)
    assert spv["w_pt0_i"].dtype == torch.float32 and bool(torch.isfinite(spv["w_pt0_i"]).all())
    assert spv["hw0_c"] == (HC, WC) and spv["hw1_c"] == (HC, WC)
    assert spv["num_gt"].shape == (2,) and spv["num_gt"].dtype == torch.int64
    # cell (col, row) sits on pixel (8 col, 8 row), row-major
    assert spv["pt1_i"][0, 0].tolist() == [0, 0] and spv["pt1_i"][1, 21].tolist() == [8, 8]
    assert spv["pt1_i"][0, L - 1].tolist() == [8 * (WC - 1), 8 * (HC - 1)]
    assert bool(spv["mask0_c"].all()) and bool(spv["mask1_c"].all())  # closed rooms
    bare = coarse_supervision({k: v for k, v in batch.items() if not k.startswith("mask")})
    assert "mask0_c" not in bare and "mask1_c" not in bare
    assert torch.equal(bare["conf_gt"], spv["conf_gt"])


def test_enough_matches_and_conf_gt_equals_ids(spv: dict) -> None:
    assert bool((spv["num_gt"] > 20).all())
    k = int(spv["num_gt"].sum())
    assert spv["spv_b_ids"].shape == (k,) and int(spv["conf_gt"].sum()) == k
    b, i, j = spv["spv_b_ids"], spv["spv_i_ids"], spv["spv_j_ids"]
    assert bool(spv["conf_gt"][b, i, j].all())
    nz = torch.nonzero(spv["conf_gt"])
    assert torch.equal(nz, torch.stack([b, i, j], 1))  # row-major in (b, i)
    assert torch.equal(torch.bincount(b, minlength=2), spv["num_gt"])
    # one match per row and per column
    assert int(spv["conf_gt"].sum(2).max()) == 1 and int(spv["conf_gt"].sum(1).max()) == 1


def test_gt_matches_are_3d_consistent(spv: dict, batch: dict) -> None:
    radius = S * 0.5 * math.sqrt(2) + 1e-3
    for b in range(2):
        pairs = sorted(_gt_pairs(spv, b))
        i = np.array([p[0] for p in pairs])
        j = np.array([p[1] for p in pairs])
        xy0, xy1 = _cells(i, WC), _cells(j, WC)
        X0 = _lift(_np(batch, "depth0", b), _np(batch, "K0", b), xy0)
        X1 = _lift(_np(batch, "depth1", b), _np(batch, "K1", b), xy1)
        assert (X0[:, 2] > 0).all() and (X1[:, 2] > 0).all()
        x01, _ = _project(_np(batch, "K1", b), _np(batch, "T_0to1", b), X0)
        x10, _ = _project(_np(batch, "K0", b), _np(batch, "T_1to0", b), X1)
        assert np.abs(x01 - xy1).max() <= S / 2 + 1e-3  # rounding to the nearest cell
        assert np.linalg.norm(x01 - xy1, axis=1).max() <= radius
        assert np.linalg.norm(x10 - xy0, axis=1).max() <= radius
        w = spv["w_pt0_i"][b, torch.as_tensor(i)].double().numpy()
        assert np.linalg.norm(x01 - w, axis=1).max() < 0.5
        # both lifts are the same 3D point up to the cell quantisation
        X0in1 = X0 @ _np(batch, "T_0to1", b)[:3, :3].T + _np(batch, "T_0to1", b)[:3, 3]
        gap = np.linalg.norm(X0in1 - X1, axis=1) / X1[:, 2]
        f = _np(batch, "K1", b)[0, 0]
        assert np.median(gap) < radius / f * 2


def test_mutual_nearest_neighbours_match_reference(spv: dict, batch: dict) -> None:
    for b in range(2):
        mine = _gt_pairs(spv, b)
        assert mine == _reference_pairs(batch, b)
        w = spv["w_pt0_i"][b]
        for i, j in mine:
            assert (w[i] / S).round().tolist() == [j % WC, j // WC]


def test_invalid_cells_get_far_coordinates(spv: dict) -> None:
    has_gt = spv["conf_gt"].any(2)
    far = (spv["w_pt0_i"] == INVALID_WARP_PX).all(-1)
    assert not bool((has_gt & far).any())
    assert bool(far.any())  # some cells leave the view or are occluded


def test_no_depth_gives_dummy(batch: dict) -> None:
    empty = dict(batch, depth1=torch.zeros_like(batch["depth1"]))
    out = coarse_supervision(empty)
    assert not bool(out["conf_gt"].any()) and out["num_gt"].tolist() == [0, 0]
    for key in ("spv_b_ids", "spv_i_ids", "spv_j_ids"):
        assert out[key].tolist() == [0]
    assert bool((out["w_pt0_i"] == INVALID_WARP_PX).all())


def test_depth_consistency_removes_matches(batch: dict, spv: dict) -> None:
    # depth1 off by 40% everywhere: every warp fails the relative 0.2 check
    out = coarse_supervision(dict(batch, depth1=batch["depth1"] * 1.4))
    assert int(out["num_gt"].sum()) == 0
    loose = coarse_supervision(dict(batch, depth1=batch["depth1"] * 1.4), depth_tol=0.5)
    assert bool((loose["num_gt"] > 0).all())
    # a corrupted block of depth1 kills exactly the GT matches landing in it
    depth1 = batch["depth1"].clone()
    depth1[0, 40:80, 60:120] *= 2.0
    out = coarse_supervision(dict(batch, depth1=depth1))
    lost = _gt_pairs(spv, 0) - _gt_pairs(out, 0)
    assert lost and _gt_pairs(out, 0) <= _gt_pairs(spv, 0)
    assert _gt_pairs(out, 1) == _gt_pairs(spv, 1)


def test_masks_restrict_matches(batch: dict, spv: dict) -> None:
    mask1 = torch.ones(2, H, W, dtype=torch.bool)
    mask1[:, :, 80:] = False  # cells with col >= 10 are padding
    out = coarse_supervision(dict(batch, mask1=mask1))
    assert out["mask0_c"].shape == (2, HC * WC) and bool(out["mask0_c"].all())
    assert int(out["mask1_c"].sum()) == 2 * HC * 10
    j = out["spv_j_ids"]
    assert bool((j % WC < 10).all())
    kept = {(i, j) for i, j in _gt_pairs(spv, 0) if j % WC < 10}
    assert _gt_pairs(out, 0) == kept


def test_t_1to0_optional_and_float64(batch: dict, spv: dict) -> None:
    no_inv = {k: v for k, v in batch.items() if k != "T_1to0"}
    out = coarse_supervision(no_inv)
    assert torch.equal(out["conf_gt"], spv["conf_gt"])
    f64 = {k: v.double() if isinstance(v, torch.Tensor) and v.is_floating_point() else v
           for k, v in batch.items()}
    out64 = coarse_supervision(f64)
    assert out64["w_pt0_i"].dtype == torch.float64
    assert torch.equal(out64["conf_gt"], spv["conf_gt"])


def test_grid_of_non_multiple_size_matches_kornia() -> None:
    from kornia.feature import LoFTR

    h, w = 100, 130
    item = RenderedTwoView("train", seed=0, num_pairs=1, image_size=(h, w))[0]
    out = coarse_supervision(default_collate([item]))
    with torch.no_grad():
        feats = LoFTR(pretrained=None).eval().extract_features(item["image0"][None])
    assert out["hw0_c"] == tuple(feats["coarse"].shape[2:]) == (13, 17)
    assert out["pt1_i"][0, -1].tolist() == [8 * 16, 8 * 12]


def test_fine_supervision_inverts(batch: dict) -> None:
    f64 = {k: v.double() if isinstance(v, torch.Tensor) and v.is_floating_point() else v
           for k, v in batch.items()}
    out = coarse_supervision(f64)
    g = torch.Generator().manual_seed(0)
    b = torch.cat([out["spv_b_ids"], torch.randint(0, 2, (50,), generator=g)])
    i = torch.cat([out["spv_i_ids"], torch.randint(0, HC * WC, (50,), generator=g)])
    j = torch.cat([out["spv_j_ids"], torch.randint(0, HC * WC, (50,), generator=g)])
    gt = fine_supervision(out, b, i, j, stride_f=2, window=5)
    assert gt.shape == (len(b), 2)
    torch.testing.assert_close(out["pt1_i"][b, j] + gt * 2 * 2, out["w_pt0_i"][b, i],
                               rtol=0, atol=1e-5)
    # GT matches are within half a coarse cell: |offset| <= 4 px = 1 window unit
    k = len(out["spv_b_ids"])
    assert float(gt[:k].abs().max()) <= 1.0 + 1e-6
    gt3 = fine_supervision(out, b, i, j, stride_f=1, window=3)
    torch.testing.assert_close(gt3, gt * 4)  # (w - p) / 1 / 1 vs (w - p) / 2 / 2


def test_bad_inputs_raise(batch: dict, spv: dict) -> None:
    with pytest.raises(ValueError, match="depth1"):
        coarse_supervision({k: v for k, v in batch.items() if k != "depth1"})
    with pytest.raises(ValueError, match="depth0"):
        coarse_supervision(dict(batch, depth0=batch["depth0"][:, :-1]))
    with pytest.raises(ValueError, match="K1"):
        coarse_supervision(dict(batch, K1=batch["K1"][:1]))
    with pytest.raises(ValueError, match="mask0"):
        coarse_supervision(dict(batch, mask0=torch.ones(2, H, W + 1, dtype=torch.bool)))
    ids = spv["spv_b_ids"]
    with pytest.raises(ValueError, match="j_ids"):
        fine_supervision(spv, ids, ids, ids[:-1])
    with pytest.raises(ValueError, match="window"):
        fine_supervision(spv, ids, ids, ids, window=4)
