"""Tests for twoview.data.synthetic (the embedded default dataset) and collate_pairs."""

from __future__ import annotations

import re

import numpy as np
import pytest
import torch
from torch.utils.data import DataLoader, default_collate

from twoview.data import SPLITS, SyntheticConfig, SyntheticTwoView, collate_pairs, resolve_split

SMALL = {"num_matches": (128, 256)}
ITEM_KEYS = {
    "x0", "x1", "tau", "mask", "is_inlier", "outlier_type", "K0", "K1", "T_0to1", "F_gt", "E_gt",
    "x0_gt", "x1_gt", "noise_px", "outlier_ratio", "pair_id", "image_size", "tau_schema",
}  # fmt: skip


# --------------------------------------------------------------------------- helpers
def _np(item: dict) -> dict:
    return {k: v.numpy().astype(np.float64) if v.dtype.is_floating_point else v.numpy()
            for k, v in item.items() if isinstance(v, torch.Tensor)}  # fmt: skip


def _valid(item: dict) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    m = item["mask"].numpy()
    return (item["x0"].numpy()[m].astype(np.float64), item["x1"].numpy()[m].astype(np.float64),
            item["is_inlier"].numpy()[m], item["outlier_type"].numpy()[m])  # fmt: skip


def _h(x: np.ndarray) -> np.ndarray:
    return np.concatenate([x, np.ones((len(x), 1))], axis=1)


def _sampson(F: np.ndarray, x0: np.ndarray, x1: np.ndarray) -> np.ndarray:
    a, b = _h(x0) @ F.T, _h(x1) @ F
    num = np.sum(_h(x1) * a, axis=1)
    return np.abs(num) / np.sqrt(a[:, 0] ** 2 + a[:, 1] ** 2 + b[:, 0] ** 2 + b[:, 1] ** 2)


def _eight_point(x0: np.ndarray, x1: np.ndarray) -> np.ndarray:
    """Normalised 8-point F (rank 2) from >= 8 matches."""

    def normalise(x):
        c = x.mean(0)
        s = np.sqrt(2.0) / np.mean(np.linalg.norm(x - c, axis=1))
        T = np.array([[s, 0, -s * c[0]], [0, s, -s * c[1]], [0, 0, 1.0]])
        return _h(x) @ T.T, T

    a, t0 = normalise(x0)
    b, t1 = normalise(x1)
    A = (b[:, :, None] * a[:, None, :]).reshape(-1, 9)
    F = np.linalg.svd(A)[2][-1].reshape(3, 3)
    u, s, vt = np.linalg.svd(F)
    return t1.T @ (u @ np.diag([s[0], s[1], 0.0]) @ vt) @ t0


def _triangulate_depths(K0, K1, T, x0, x1) -> tuple[np.ndarray, np.ndarray]:
    """Linear (DLT) triangulation; returns depths in camera 0 and camera 1."""
    P0 = K0 @ np.eye(3, 4)
    P1 = K1 @ T[:3]
    A = np.stack([x0[:, :1] * P0[2] - P0[0], x0[:, 1:] * P0[2] - P0[1],
                  x1[:, :1] * P1[2] - P1[0], x1[:, 1:] * P1[2] - P1[1]], axis=1)  # fmt: skip
    X = np.linalg.svd(A)[2][:, -1]
    X = X[:, :3] / X[:, 3:]
    return X[:, 2], (X @ T[:3, :3].T + T[:3, 3])[:, 2]


def _auroc(score: np.ndarray, label: np.ndarray) -> float:
    """Rank-based (Mann-Whitney) AUROC with average ranks for ties."""
    order = np.argsort(score, kind="mergesort")
    ranks = np.empty(len(score))
    sorted_s = score[order]
    _, start, counts = np.unique(sorted_s, return_index=True, return_counts=True)
    avg = start + (counts + 1) / 2.0
    ranks[order] = np.repeat(avg, counts)
    n_pos, n_neg = label.sum(), (~label).sum()
    return float((ranks[label].sum() - n_pos * (n_pos + 1) / 2.0) / (n_pos * n_neg))


@pytest.fixture(scope="module")
def hard_items() -> list[dict]:
    ds = SyntheticTwoView("hard", **SMALL)
    return [ds[i] for i in range(12)]


# --------------------------------------------------------------------------- contract
def test_auroc_helper() -> None:
    y = np.array([False, False, True, True])
    assert _auroc(np.array([0.0, 1.0, 2.0, 3.0]), y) == 1.0
    assert _auroc(np.array([3.0, 2.0, 1.0, 0.0]), y) == 0.0
    assert _auroc(np.ones(4), y) == 0.5


def test_item_contract(hard_items: list[dict]) -> None:
    ds = SyntheticTwoView("hard", **SMALL)
    M = ds.max_matches
    assert M == 256
    item = hard_items[3]
    assert set(item) == ITEM_KEYS
    shapes = {"x0": (M, 2), "x1": (M, 2), "tau": (M, 4), "mask": (M,), "is_inlier": (M,),
              "outlier_type": (M,), "K0": (3, 3), "K1": (3, 3), "T_0to1": (4, 4), "F_gt": (3, 3),
              "E_gt": (3, 3), "x0_gt": (64, 2), "x1_gt": (64, 2), "image_size": (2,)}  # fmt: skip
    for k, shape in shapes.items():
        assert tuple(item[k].shape) == shape, k
    for k in ("x0", "x1", "tau", "K0", "K1", "T_0to1", "F_gt", "E_gt", "x0_gt", "x1_gt"):
        assert item[k].dtype == torch.float32, k
    assert item["mask"].dtype == torch.bool and item["is_inlier"].dtype == torch.bool
    assert item["outlier_type"].dtype == torch.int8
    assert item["image_size"].tolist() == [480, 640]
    assert isinstance(item["noise_px"], float) and isinstance(item["outlier_ratio"], float)
    assert item["pair_id"] == "synthetic_hard/000003"
    for it in hard_items:
        m = it["mask"]
        assert 128 <= int(m.sum()) <= 256
        assert not bool(it["is_inlier"][~m].any())
        for k in ("x0", "x1", "tau", "outlier_type"):
            assert bool((it[k][~m] == 0).all()), k
        assert bool(torch.isfinite(it["tau"]).all())
        ty = it["outlier_type"][m]
        assert torch.equal(it["is_inlier"][m], ty == 0)
        assert int(ty.min()) >= 0 and int(ty.max()) <= 4


def test_len_index_and_pair_ids() -> None:
    ds = SyntheticTwoView("train", num_pairs=5, **SMALL)
    assert len(ds) == 5
    with pytest.raises(IndexError):
        ds[5]
    assert re.fullmatch(r"synthetic_train/\d{6}", ds[4]["pair_id"])
    assert len(SyntheticTwoView("val")) == 200 and len(SyntheticTwoView("train")) == 2000


def test_determinism() -> None:
    a = SyntheticTwoView("hard", **SMALL)
    b = SyntheticTwoView("synthetic_hard", **SMALL)
    for i in (0, 7):
        ia, ib = a[i], b[i]
        for k, v in ia.items():
            if isinstance(v, torch.Tensor):
                assert torch.equal(v, ib[k]), k
            else:
                assert v == ib[k], k
    assert not torch.equal(a[0]["x0"], a[1]["x0"])
    assert not torch.equal(a[0]["K0"], SyntheticTwoView("hard", seed=1, **SMALL)[0]["K0"])
    train, val = SyntheticTwoView("train", **SMALL), SyntheticTwoView("val", **SMALL)
    assert not torch.equal(train[0]["K0"], val[0]["K0"])


# --------------------------------------------------------------------------- geometry
def test_inliers_at_noise_level(hard_items: list[dict]) -> None:
    ratios = []
    for it in hard_items:
        x0, x1, inl, _ = _valid(it)
        F = it["F_gt"].numpy().astype(np.float64)
        sigma = it["noise_px"]
        med = np.median(_sampson(F, x0[inl], x1[inl]))
        assert med < 3.0 * sigma
        ratios.append(med / sigma)
        for x in (x0, x1):  # every valid match, inlier or not, lies inside the image
            assert (x >= 0).all() and (x[:, 0] < 640).all() and (x[:, 1] < 480).all()
    # Sampson distance under isotropic noise on both points is |N(0, sigma^2)|: median 0.674.
    assert 0.5 < np.mean(ratios) < 0.85


def test_inliers_in_front_of_both_cameras() -> None:
    ds = SyntheticTwoView("hard", noise_px=(0.0, 0.0), **SMALL)
    for i in range(6):
        it = _np(ds[i])
        x0, x1, inl, _ = _valid(ds[i])
        z0, z1 = _triangulate_depths(it["K0"], it["K1"], it["T_0to1"], x0[inl], x1[inl])
        assert (z0 > 0).all() and (z1 > 0).all()
        lo, hi = ds.config.depth_range
        assert (z0 > 0.99 * lo).all() and (z0 < 1.01 * hi).all()
        g0, g1 = _triangulate_depths(it["K0"], it["K1"], it["T_0to1"], it["x0_gt"], it["x1_gt"])
        assert (g0 > 0).all() and (g1 > 0).all()


def test_gt_matches_and_matrices(hard_items: list[dict]) -> None:
    for it in hard_items:
        d = _np(it)
        F, E, K0, K1, T = d["F_gt"], d["E_gt"], d["K0"], d["K1"], d["T_0to1"]
        a, b = _h(d["x0_gt"]), _h(d["x1_gt"])
        rel = np.abs(np.sum(b * (a @ F.T), axis=1))
        rel /= np.linalg.norm(a, axis=1) * np.linalg.norm(b, axis=1) * np.linalg.norm(F)
        assert rel.max() < 1e-6
        assert abs(np.linalg.norm(F) - 1.0) < 1e-5
        R, t = T[:3, :3], T[:3, 3]
        assert np.allclose(R @ R.T, np.eye(3), atol=1e-5) and abs(np.linalg.det(R) - 1) < 1e-5
        assert np.allclose(T[3], [0, 0, 0, 1])
        tx = np.array([[0, -t[2], t[1]], [t[2], 0, -t[0]], [-t[1], t[0], 0]]) / np.linalg.norm(t)
        assert np.allclose(E, tx @ R, atol=1e-5)
        F_from_E = np.linalg.inv(K1).T @ E @ np.linalg.inv(K0)
        F_from_E /= np.linalg.norm(F_from_E)
        assert min(np.abs(F_from_E - F).max(), np.abs(F_from_E + F).max()) < 1e-5
        assert np.linalg.svd(F, compute_uv=False)[2] < 1e-6


def test_pose_and_intrinsics_ranges() -> None:
    ds = SyntheticTwoView("train", **SMALL)
    angles, focals = [], []
    for i in range(40):
        p = _np(ds[i])
        c = np.clip((np.trace(p["T_0to1"][:3, :3]) - 1) / 2, -1, 1)
        angles.append(np.degrees(np.arccos(c)))
        assert 0.2 - 1e-6 <= np.linalg.norm(p["T_0to1"][:3, 3]) <= 1.5 + 1e-6
        for K in (p["K0"], p["K1"]):
            focals.append(K[0, 0])
            assert abs(K[1, 1] / K[0, 0] - 1) <= 0.02 + 1e-6
            assert abs(K[0, 2] - 320) < 0.05 * 640 and abs(K[1, 2] - 240) < 0.05 * 480
    assert max(angles) <= 30.0 + 1e-6 and max(angles) > 15.0  # bounded but varied
    assert min(focals) >= 400 and max(focals) <= 1200 and np.ptp(focals) > 300


# --------------------------------------------------------------------------- outliers
@pytest.mark.parametrize("split", list(SPLITS))
def test_outlier_ratio_within_split_range(split: str) -> None:
    ds = SyntheticTwoView(split, **SMALL)
    lo, hi = SPLITS[split].outlier_ratio
    for i in range(5):
        it = ds[i]
        _, _, inl, _ = _valid(it)
        ratio = 1.0 - inl.mean()
        assert lo - 1e-9 <= it["outlier_ratio"] <= hi + 1e-9
        assert abs(ratio - it["outlier_ratio"]) < 1e-9


def test_split_presets() -> None:
    expect = {"train": ((0.0, 0.8), 2000), "val": ((0.0, 0.8), 200),
              "synthetic_easy": ((0.0, 0.3), 500), "synthetic_hard": ((0.5, 0.8), 500),
              "synthetic_extreme": ((0.85, 0.9), 500)}  # fmt: skip
    assert set(SPLITS) == set(expect)
    for name, (ratio, n) in expect.items():
        cfg = SPLITS[name]
        assert cfg.outlier_ratio == ratio and cfg.num_pairs == n, name
        assert cfg.num_matches == (256, 2048) and cfg.padded_length == 2048
        assert cfg.noise_px == (0.2, 2.0)
    for name in ("train", "val", "synthetic_hard"):
        assert min(SPLITS[name].outlier_weights[2:]) > 0  # structured outliers included
    assert SPLITS["train"].outlier_weights == SPLITS["val"].outlier_weights


def test_structured_outliers_present_in_hard(hard_items: list[dict]) -> None:
    counts = np.zeros(5, dtype=int)
    epi = []
    for it in hard_items:
        x0, x1, _, ty = _valid(it)
        counts += np.bincount(ty, minlength=5)
        sel = ty == 2
        epi.append(_sampson(it["F_gt"].numpy().astype(np.float64), x0[sel], x1[sel])
                   / it["noise_px"])  # fmt: skip
    assert (counts[1:] > 0).all(), counts
    epi = np.concatenate(epi)
    assert (epi < 3).mean() > 0.05  # on the epipolar line (harmless to F)
    assert (epi > 5).mean() > 0.3  # near-epipolar, truly off the line


def test_moving_object_follows_another_fundamental() -> None:
    ds = SyntheticTwoView("hard", noise_px=(0.0, 0.0), num_matches=(400, 400))
    checked = 0
    for i in range(6):
        it = ds[i]
        x0, x1, _, ty = _valid(it)
        obj = ty == 4
        if obj.sum() < 16:
            continue
        F_obj = _eight_point(x0[obj], x1[obj])
        assert np.median(_sampson(F_obj, x0[obj], x1[obj])) < 1e-2
        assert np.median(_sampson(it["F_gt"].numpy().astype(np.float64), x0[obj], x1[obj])) > 5
        checked += 1
    assert checked >= 4


def test_repeated_texture_is_a_constant_shift() -> None:
    ds = SyntheticTwoView("hard", noise_px=(0.0, 0.0), num_matches=(400, 400),
                          outlier_weights=(0, 0, 1, 0), max_structured_frac=1.0)  # fmt: skip
    it = ds[0]
    x0, x1, _, ty = _valid(it)
    rep = ty == 3
    assert rep.sum() >= 16
    # A constant image-1 shift T keeps the group on the epipolar geometry T^-T F_gt, not F_gt.
    F_rep = _eight_point(x0[rep], x1[rep])
    assert np.median(_sampson(F_rep, x0[rep], x1[rep])) < 1e-2
    assert np.median(_sampson(it["F_gt"].numpy().astype(np.float64), x0[rep], x1[rep])) > 1


def test_tau_informative_but_no_leak() -> None:
    ds = SyntheticTwoView("train", outlier_ratio=(0.3, 0.7), **SMALL)
    tau, inl, ty = [], [], []
    for i in range(16):
        it = ds[i]
        m = it["mask"].numpy()
        tau.append(it["tau"].numpy()[m])
        inl.append(it["is_inlier"].numpy()[m])
        ty.append(it["outlier_type"].numpy()[m])
    tau, inl, ty = np.concatenate(tau).astype(np.float64), np.concatenate(inl), np.concatenate(ty)
    for k in range(4):
        auc = _auroc(tau[:, k], inl)
        auc = max(auc, 1.0 - auc)
        assert 0.55 < auc < 0.97, (k, auc)
        # ranges overlap: no threshold separates inliers from outliers exactly
        assert tau[inl, k].min() < tau[~inl, k].max() and tau[~inl, k].min() < tau[inl, k].max()
    conf, std = tau[:, 0], tau[:, 3]
    assert conf.min() > 0.2 and conf.max() < 1.0 and std.min() > 0
    assert conf[inl].mean() > conf[~inl].mean() and std[inl].mean() < std[~inl].mean()
    for structured in (3, 4):  # real-looking matches: more inlier-like than uniform ones
        assert conf[ty == structured].mean() > conf[ty == 1].mean() + 0.05


# --------------------------------------------------------------------------- loading
def test_dataloader_with_collate_pairs() -> None:
    ds = SyntheticTwoView("easy", num_pairs=8, **SMALL)
    batches = list(DataLoader(ds, batch_size=4, num_workers=0, collate_fn=collate_pairs))
    assert len(batches) == 2
    b = batches[1]
    assert b["x0"].shape == (4, 256, 2) and b["tau"].shape == (4, 256, 4)
    assert b["mask"].dtype == torch.bool and b["T_0to1"].shape == (4, 4, 4)
    assert b["pair_id"] == [f"synthetic_easy/{i:06d}" for i in range(4, 8)]
    assert b["noise_px"].shape == (4,) and b["image_size"].shape == (4, 2)
    dflt = default_collate([ds[i] for i in range(4)])  # fixed max_matches: default collate works
    assert torch.equal(dflt["x1"], batches[0]["x1"]) and dflt["pair_id"] == batches[0]["pair_id"]


def test_collate_pads_variable_lengths() -> None:
    a = SyntheticTwoView("hard", num_matches=(64, 100))[0]
    b = SyntheticTwoView("hard", num_matches=(128, 200))[1]
    batch = collate_pairs([a, b])
    assert batch["x0"].shape == (2, 200, 2) and batch["mask"].shape == (2, 200)
    assert not bool(batch["mask"][0, 100:].any()) and not bool(batch["is_inlier"][0, 100:].any())
    assert torch.equal(batch["x0"][0, :100], a["x0"]) and torch.equal(batch["tau"][1], b["tau"])
    assert int(batch["mask"][0].sum()) == int(a["mask"].sum())
    with pytest.raises(ValueError):
        collate_pairs([])


# --------------------------------------------------------------------------- config
def test_split_names() -> None:
    assert resolve_split("hard") == resolve_split("synthetic_hard") == "synthetic_hard"
    assert resolve_split("synthetic_train") == "train" and resolve_split("Val") == "val"
    with pytest.raises(ValueError, match="synthetic_extreme"):
        SyntheticTwoView("megadepth")


def test_overrides() -> None:
    ds = SyntheticTwoView("train", num_pairs=3, num_matches=(40, 50), outlier_ratio=(0.5, 0.6),
                          noise_px=[0.5, 0.5], outlier_weights=(1, 0, 0, 0), num_gt=10)  # fmt: skip
    assert len(ds) == 3 and ds.max_matches == 50 and isinstance(ds.config.noise_px, tuple)
    assert SPLITS["train"].num_matches == (256, 2048)  # presets untouched
    for i in range(3):
        it = ds[i]
        n = int(it["mask"].sum())
        assert 40 <= n <= 50 and 0.5 <= it["outlier_ratio"] <= 0.6
        assert it["noise_px"] == 0.5 and it["x0_gt"].shape == (10, 2)
        assert set(it["outlier_type"][it["mask"]].tolist()) == {0, 1}
    assert SyntheticTwoView("hard", max_matches=300, **SMALL)[0]["x0"].shape == (300, 2)
    with pytest.raises(ValueError):
        SyntheticTwoView("hard", max_matches=100, **SMALL)
    with pytest.raises(ValueError):
        SyntheticConfig(outlier_ratio=(0.6, 0.5))
    with pytest.raises(TypeError, match="num_matchez"):
        SyntheticTwoView("hard", num_matchez=(1, 2))
    with pytest.raises(AttributeError):
        ds.config.num_pairs = 7  # frozen
