"""Tests for twoview.data.rendered: contract, determinism and exactness of the GT geometry."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import torch

from twoview.data import RenderedTwoView
from twoview.data.depth_matches import gt_matches
from twoview.data.rendered import cast_rays
from twoview.data.rendered_scene import _textures
from twoview.geometry.warp import warp_points, warp_with_depth

ROOT = Path(__file__).resolve().parents[2]
H, W = 240, 320


@pytest.fixture(scope="module")
def ds() -> RenderedTwoView:
    return RenderedTwoView("test", seed=0, num_pairs=6)


@pytest.fixture(scope="module")
def items(ds: RenderedTwoView) -> list[dict]:
    return [ds[i] for i in range(3)]


def test_contract(items: list[dict]) -> None:
    item = items[0]
    for v in (0, 1):
        assert item[f"image{v}"].shape == (1, H, W) and item[f"image{v}"].dtype == torch.float32
        assert item[f"depth{v}"].shape == (H, W) and item[f"depth{v}"].dtype == torch.float32
        assert item[f"mask{v}"].shape == (H, W) and item[f"mask{v}"].dtype == torch.bool
        assert item[f"K{v}"].shape == (3, 3) and item[f"K{v}"].dtype == torch.float32
        img = item[f"image{v}"]
        assert img.min() >= 0 and img.max() <= 1
    assert item["T_0to1"].shape == (4, 4) and item["T_0to1"].dtype == torch.float32
    assert torch.allclose(item["T_0to1"] @ item["T_1to0"], torch.eye(4), atol=1e-5)
    assert [it["pair_id"] for it in items] == [f"rendered_test/{i:06d}" for i in range(3)]
    R = item["T_0to1"][:3, :3].double()
    assert torch.allclose(R @ R.T, torch.eye(3, dtype=torch.float64), atol=1e-5)


def test_pose_ranges(ds: RenderedTwoView) -> None:
    big = RenderedTwoView("train", seed=3, num_pairs=40)
    for i in range(40):
        _, _, _, T0, T1 = big.scene(i)
        T = T1 @ np.linalg.inv(T0)
        angle = np.rad2deg(np.arccos(np.clip((np.trace(T[:3, :3]) - 1) / 2, -1, 1)))
        assert angle <= 20.0 + 1e-6
        assert 0.1 - 1e-9 <= np.linalg.norm(T[:3, 3]) <= 0.8 + 1e-9


def test_determinism_and_splits(ds: RenderedTwoView, items: list[dict]) -> None:
    again = RenderedTwoView("test", seed=0, num_pairs=6)[1]
    for key in ("image0", "image1", "depth0", "depth1", "T_0to1", "K1"):
        assert torch.equal(again[key], items[1][key]), key
    other_seed = RenderedTwoView("test", seed=1, num_pairs=6)[1]
    other_split = RenderedTwoView("val", seed=0, num_pairs=6)[1]
    assert not torch.equal(other_seed["image0"], items[1]["image0"])
    assert not torch.equal(other_split["image0"], items[1]["image0"])
    assert not torch.equal(items[0]["image0"], items[1]["image0"])
    with pytest.raises(IndexError):
        ds[6]
    with pytest.raises(ValueError):
        RenderedTwoView("nope")


def test_texture_mask_depth(items: list[dict]) -> None:
    for item in items:
        for v in (0, 1):
            img, mask, depth = item[f"image{v}"][0], item[f"mask{v}"], item[f"depth{v}"]
            assert img.std() > 0.08
            assert mask.float().mean() > 0.95
            assert (depth[mask] > 0).all() and (depth[~mask] == 0).all()
            assert depth.max() < 20
            # locally textured, not flat: image gradients are non-trivial
            assert (img[:, 1:] - img[:, :-1]).abs().mean() > 0.01


def test_texture_cache_changes_nothing(ds: RenderedTwoView) -> None:
    warm = ds[5]  # rendered with the cached textures
    _textures.cache_clear()
    cold = ds[5]  # the textures are loaded again
    for key in ("image0", "image1", "depth0", "depth1", "mask0", "mask1"):
        assert torch.equal(warm[key], cold[key]), key


def _warp(x0, z0, K0, K1, T) -> tuple[torch.Tensor, torch.Tensor]:  # noqa: ANN001
    """warp_points of one pair's (N, 2) pixels at (N,) depths (numpy or torch)."""
    x1, z1 = warp_points(*(torch.as_tensor(np.asarray(v), dtype=torch.float64)[None]
                           for v in (x0, z0, K0, K1, T)))
    return x1[0], z1[0]


def _sample_bilinear(depth: torch.Tensor, xy: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """Bilinear depth at (N, 2) points of an (H, W) map; valid where all 4 taps are > 0."""
    h, w = depth.shape
    x, y = xy[:, 0], xy[:, 1]
    inside = (x >= 0) & (y >= 0) & (x <= w - 1) & (y <= h - 1)
    x, y = x.clamp(0, w - 1), y.clamp(0, h - 1)
    x0, y0 = x.floor().long().clamp(max=w - 2), y.floor().long().clamp(max=h - 2)
    ax, ay = x - x0, y - y0
    taps = [depth[y0, x0], depth[y0, x0 + 1], depth[y0 + 1, x0], depth[y0 + 1, x0 + 1]]
    val = ((1 - ay) * ((1 - ax) * taps[0] + ax * taps[1])
           + ay * ((1 - ax) * taps[2] + ax * taps[3]))
    valid = inside & torch.stack(taps).gt(0).all(0)
    return torch.where(valid, val, torch.zeros_like(val)), valid


def test_warp_with_depth_map_equals_warp_at_pixel_depths(items: list[dict]) -> None:
    """Reading depth0 at integer pixels is the warp of those pixels at their depths."""
    item = items[0]
    x0 = torch.tensor([[10.0, 20.0], [100.0, 150.0], [300.0, 5.0]])
    d = item["depth0"][x0[:, 1].long(), x0[:, 0].long()]
    a, za = _warp(x0, d, item["K0"], item["K1"], item["T_0to1"])
    b, valid = warp_with_depth(x0[None], item["depth0"][None], item["depth1"][None],
                               item["K0"][None], item["K1"][None], item["T_0to1"][None])
    c, zc = _warp(x0.numpy(), d.numpy(), item["K0"].numpy(), item["K1"].numpy(),
                  item["T_0to1"].numpy())
    assert c.shape == (3, 2) and zc.shape == (3,) and bool((za > 0).all())
    assert torch.allclose(a.float(), b[0]) and torch.equal(a, c) and torch.equal(za, zc)
    depth0 = item["depth0"].clone()
    depth0[20, 10] = 0.0
    _, bad = warp_with_depth(x0[None], depth0[None], item["depth1"][None], item["K0"][None],
                             item["K1"][None], item["T_0to1"][None])
    assert not bool(bad[0, 0]) and bad[0, 1:].tolist() == valid[0, 1:].tolist()


def _backproject(x: torch.Tensor, z: torch.Tensor, K: torch.Tensor) -> torch.Tensor:
    hom = torch.cat([x, torch.ones_like(x[:, :1])], 1).double()
    return hom @ torch.linalg.inv(K.double()).T * z.double()[:, None]


@pytest.mark.parametrize("index", [0, 1, 2])
def test_supervision_depth_and_reprojection(items: list[dict], index: int) -> None:
    """Warped GT points land on the same scene point: depth1 agrees, reprojection < 0.5 px."""
    item = items[index]
    rng = np.random.default_rng(index)
    flat = torch.nonzero(item["mask0"].ravel()).ravel().numpy()
    idx = rng.choice(flat, 2000, replace=False)
    x0 = torch.from_numpy(np.stack([idx % W, idx // W], 1).astype(np.float64))
    d0 = item["depth0"].double().ravel()[torch.from_numpy(idx)]
    x1, z1 = _warp(x0, d0, item["K0"], item["K1"], item["T_0to1"])
    read, valid = _sample_bilinear(item["depth1"].double(), x1)
    valid &= z1 > 0
    assert valid.float().mean() > 0.5  # the views overlap
    rel = (read[valid] - z1[valid]).abs() / z1[valid]
    visible = rel < 1e-2
    assert visible.float().mean() > 0.8  # most are non-occluded and consistent
    assert rel.median() < 1e-3
    # back through depth1 at x1 into camera 0: reprojection error
    X1 = _backproject(x1[valid][visible], read[valid][visible], item["K1"])
    T10 = item["T_1to0"].double()
    X0 = X1 @ T10[:3, :3].T + T10[:3, 3]
    p = X0 @ item["K0"].double().T
    err = (p[:, :2] / p[:, 2:] - x0[valid][visible]).norm(dim=1)
    assert err.median() < 0.05 and (err < 0.5).float().mean() > 0.99


@pytest.mark.parametrize("index", [0, 1, 2])
def test_supervision_analytic_and_photometric(ds: RenderedTwoView, items: list[dict],
                                              index: int) -> None:
    """Casting camera-1 rays through the GT x1 hits the same plane point seen at x0; the
    rendered intensities agree."""
    item = items[index]
    x0, x1 = gt_matches(item, num=1500, seed=index)
    assert len(x0) > 600 and x0.dtype == torch.float32 and x1.shape == x0.shape
    scene, K0, K1, T0, T1 = ds.scene(index)
    d0, plane0, uv0 = cast_rays(scene, K0, T0, x0.double().numpy())
    d1, plane1, uv1 = cast_rays(scene, K1, T1, x1.double().numpy())
    same = plane0 == plane1
    assert same.mean() > 0.99  # exceptions: x1 within float32 rounding of a plane edge
    dist = np.linalg.norm(uv0[same] - uv1[same], axis=1)
    assert np.median(dist) < 1e-4 and np.quantile(dist, 0.99) < 1e-2  # metres
    assert np.allclose(d0, item["depth0"].double().numpy()[x0[:, 1].long(), x0[:, 0].long()],
                       rtol=1e-5)
    img1 = item["image1"][0].double()
    i0 = item["image0"][0][x0[:, 1].long(), x0[:, 0].long()].double()
    xy = x1.double()
    xf, yf = xy[:, 0].floor().long(), xy[:, 1].floor().long()
    ax, ay = xy[:, 0] - xf, xy[:, 1] - yf
    x2, y2 = (xf + 1).clamp(max=W - 1), (yf + 1).clamp(max=H - 1)
    i1 = ((1 - ay) * ((1 - ax) * img1[yf, xf] + ax * img1[yf, x2])
          + ay * ((1 - ax) * img1[y2, xf] + ax * img1[y2, x2]))
    diff = (i0 - i1).abs()
    assert diff.median() < 0.03
    # control: shuffled correspondences disagree far more
    shuffled = (i0 - i1[torch.randperm(len(i1), generator=torch.Generator().manual_seed(0))])
    assert shuffled.abs().median() > 3 * diff.median()


def test_occlusion_check_matches_analytic_visibility() -> None:
    """gt_matches keeps a warped pixel iff camera 1's ray through x1 sees the same plane."""
    index = 6  # a pair with ~5% occluded pixels
    full = RenderedTwoView("test", seed=0, num_pairs=7)
    item = full[index]
    scene, K0, K1, T0, T1 = full.scene(index)
    ys, xs = np.mgrid[0:H:3, 0:W:3]
    x0 = np.stack([xs.ravel(), ys.ravel()], 1).astype(np.float64)
    d0, plane0, uv0 = cast_rays(scene, K0, T0, x0)
    T = T1 @ np.linalg.inv(T0)
    x1, z1 = (v.numpy() for v in _warp(x0, d0, K0, K1, T))
    inside = ((x1[:, 0] >= 0) & (x1[:, 1] >= 0) & (x1[:, 0] <= W - 1) & (x1[:, 1] <= H - 1)
              & (z1 > 0))
    _, plane1, uv1 = cast_rays(scene, K1, T1, x1[inside])
    seen = (plane1 == plane0[inside]) & (np.linalg.norm(uv1 - uv0[inside], axis=1) < 1e-3)
    assert (~seen).sum() > 50  # occlusions exist in this pair
    # gt_matches' check: warp_with_depth with its default tolerance
    f64 = [torch.as_tensor(np.asarray(v), dtype=torch.float64)[None]
           for v in (x0, item["depth0"], item["depth1"], K0, K1, T)]
    _, ok = warp_with_depth(*f64, depth_tol=1e-2)
    kept = ok[0].numpy()[inside]
    assert (kept == seen).mean() > 0.98
    assert (kept & ~seen).mean() < 0.005  # occluded points are (almost) never kept


def test_eval_end_to_end(tmp_path: Path) -> None:
    env = dict(os.environ, WANDB_MODE="offline", HYDRA_FULL_ERROR="0", OMP_NUM_THREADS="1")
    proc = subprocess.run(
        [sys.executable, "eval.py", "benchmark=rendered", "matcher=sift", "estimator=magsac_px",
         "benchmark.max_pairs=3", "progress=false", f"hydra.run.dir={tmp_path}"],
        cwd=ROOT, env=env, text=True, capture_output=True, timeout=240)
    assert proc.returncode == 0, proc.stderr[-3000:]
    result = json.loads((tmp_path / "results.json").read_text())
    assert result["benchmark"] == "rendered" and result["n_pairs"] == 3
    assert [p["id"] for p in result["per_pair"]] == [f"rendered_test/{i:06d}" for i in range(3)]
    assert result["auc@20"] > 0.5  # SIFT + MAGSAC recovers the exact synthetic poses
