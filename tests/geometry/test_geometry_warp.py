"""warp_with_depth: closed-form cases, rendered round trips, the depth check and the guards."""

from __future__ import annotations

import numpy as np
import pytest
import torch
import torch.nn.functional as F
from torch.utils.data import default_collate

from twoview.data import RenderedTwoView
from twoview.geometry import warp_with_depth
from twoview.geometry.warp import warp_points

H, W = 120, 160


@pytest.fixture(scope="module")
def pairs() -> dict:
    ds = RenderedTwoView("train", seed=0, num_pairs=4, image_size=(H, W))
    return default_collate([ds[i] for i in range(2)])


def _pixels(b: int, step: int = 1) -> torch.Tensor:
    ys, xs = torch.meshgrid(torch.arange(0, H, step), torch.arange(0, W, step), indexing="ij")
    return torch.stack([xs, ys], -1).reshape(1, -1, 2).float().expand(b, -1, -1)


def _warp01(p: dict, x0: torch.Tensor, **kw: float) -> tuple[torch.Tensor, torch.Tensor]:
    return warp_with_depth(x0, p["depth0"], p["depth1"], p["K0"], p["K1"], p["T_0to1"], **kw)


def _identity_case(dtype: torch.dtype) -> tuple[torch.Tensor, ...]:
    K = torch.tensor([[100.0, 0, 31.5], [0, 110.0, 23.5], [0, 0, 1]], dtype=dtype)[None]
    depth = torch.full((1, 48, 64), 2.5, dtype=dtype)
    return depth, K, torch.eye(4, dtype=dtype)[None]


@pytest.mark.parametrize("dtype", [torch.float32, torch.float64])
def test_identity_pose_constant_depth(dtype: torch.dtype) -> None:
    depth, K, T = _identity_case(dtype)
    x0 = torch.tensor([[[0.0, 0.0], [63.0, 47.0], [10.3, 20.7], [-0.4, 5.0],
                        [-0.6, 5.0], [64.0, 5.0], [5.0, 47.6]]], dtype=dtype)
    x1, valid = warp_with_depth(x0, depth, depth, K, K, T)
    assert x1.dtype == dtype and valid.dtype == torch.bool and x1.shape == (1, 7, 2)
    torch.testing.assert_close(x1[:, :4], x0[:, :4], rtol=0, atol=1e-5)
    # the last three round to a pixel outside the image
    assert valid.tolist() == [[True, True, True, True, False, False, False]]
    assert bool(torch.isfinite(x1).all())


def test_pure_translation_shift_and_behind_camera() -> None:
    depth, K, T = _identity_case(torch.float64)
    T = T.clone()
    T[0, 0, 3] = 0.25  # X1 = X0 + (0.25, 0, 0): a shift of f * 0.25 / z = 10 px
    x0 = torch.tensor([[[20.0, 10.0], [60.0, 10.0]]], dtype=torch.float64)
    x1, valid = warp_with_depth(x0, depth, depth, K, K, T)
    torch.testing.assert_close(x1[0, 0], torch.tensor([30.0, 10.0], dtype=torch.float64))
    assert valid.tolist() == [[True, False]]  # 70 > 63: out of image 1
    T[0, 2, 3] = -3.0  # every point now lies behind camera 1
    x1, valid = warp_with_depth(x0, depth, depth, K, K, T)
    assert not bool(valid.any()) and bool(torch.isfinite(x1).all())


def test_zero_depth_is_invalid() -> None:
    depth, K, T = _identity_case(torch.float64)
    depth0 = depth.clone()
    depth0[0, 10, 20] = 0.0
    x0 = torch.tensor([[[20.2, 9.8], [21.0, 10.0]]], dtype=torch.float64)
    _, valid = warp_with_depth(x0, depth0, depth, K, K, T)
    assert valid.tolist() == [[False, True]]
    depth1 = depth.clone()
    depth1[0, 10, 21] = 0.0
    _, valid = warp_with_depth(x0, depth, depth1, K, K, T)
    assert valid.tolist() == [[True, False]]


def _closed_form_warp(x0: torch.Tensor, depth0: torch.Tensor, K0: torch.Tensor,
                      K1: torch.Tensor, T: torch.Tensor) -> tuple[np.ndarray, np.ndarray]:
    """One pair's warp in numpy float64, the depth read at the nearest pixel."""
    x = x0.double().numpy()
    d = depth0.double().numpy()[np.round(x[:, 1]).astype(int), np.round(x[:, 0]).astype(int)]
    X0 = np.c_[x, np.ones(len(x))] @ np.linalg.inv(K0.double().numpy()).T * d[:, None]
    T = T.double().numpy()
    X1 = X0 @ T[:3, :3].T + T[:3, 3]
    p = X1 @ K1.double().numpy().T
    return p[:, :2] / p[:, 2:], X1[:, 2]


def test_matches_closed_form_warp(pairs: dict) -> None:
    x0 = _pixels(2, step=3)
    x1, valid = _warp01(pairs, x0)
    assert valid.float().mean() > 0.5
    for b in range(2):
        ref, z1 = _closed_form_warp(x0[b], pairs["depth0"][b], pairs["K0"][b], pairs["K1"][b],
                                    pairs["T_0to1"][b])
        sel = valid[b].numpy()
        assert bool((z1[sel] > 0).all())
        torch.testing.assert_close(x1[b][valid[b]], torch.from_numpy(ref[sel]).float(), rtol=0,
                                   atol=1e-3)


def test_warp_points_is_the_warp_of_warp_with_depth(pairs: dict) -> None:
    x0 = _pixels(2, step=4).double()
    z0 = pairs["depth0"][:, ::4, ::4].reshape(2, -1).double()
    x1, z1 = warp_points(x0, z0, pairs["K0"], pairs["K1"], pairs["T_0to1"])
    ref, valid = _warp01(pairs, x0)
    assert x1.dtype == z1.dtype == torch.float64 and z1.shape == (2, x0.shape[1])
    assert bool((z1[valid] > 0).all()) and bool(torch.isfinite(x1).all())
    torch.testing.assert_close(x1[valid], ref[valid], rtol=0, atol=1e-9)
    with pytest.raises(ValueError, match="z0"):
        warp_points(x0, z0[:, :-1], pairs["K0"], pairs["K1"], pairs["T_0to1"])


def test_round_trip_returns_to_start(pairs: dict) -> None:
    x0 = _pixels(2)
    x1, valid = _warp01(pairs, x0)
    back, valid_back = warp_with_depth(x1, pairs["depth1"], pairs["depth0"], pairs["K1"],
                                       pairs["K0"], pairs["T_1to0"])
    ok = valid & valid_back
    assert ok.float().mean() > 0.6
    err = (back - x0).norm(dim=-1)
    assert float(err[ok].quantile(0.99)) < 1.0
    assert float(err[ok].median()) < 0.1
    # away from depth edges (7x7 neighbourhood within 10% in depth) every point comes back
    d = pairs["depth0"][:, None]
    hi, lo = F.max_pool2d(d, 7, 1, 3), -F.max_pool2d(-d, 7, 1, 3)
    smooth = ((hi - lo) / hi.clamp(min=1e-6) < 0.1).reshape(2, -1)
    assert (ok & smooth).sum() > 1000
    assert float(err[ok & smooth].max()) < 1.0


def test_depth_inconsistency_rejects(pairs: dict) -> None:
    x0 = _pixels(2, step=5)
    x1, valid = _warp01(pairs, x0)
    b_ids, n_ids = torch.nonzero(valid, as_tuple=True)
    hit = (b_ids % 2 == 0) & (n_ids % 3 == 0)  # corrupt depth1 where these points land
    cols = x1[b_ids, n_ids, 0].round().long()
    rows = x1[b_ids, n_ids, 1].round().long()
    for scale, tol, survives in ((1.5, 0.2, False), (1.1, 0.2, True), (1.5, 0.6, True),
                                 (0.0, 0.6, False)):
        depth1 = pairs["depth1"].clone()
        depth1[b_ids[hit], rows[hit], cols[hit]] *= scale
        _, v = warp_with_depth(x0, pairs["depth0"], depth1, pairs["K0"], pairs["K1"],
                               pairs["T_0to1"], depth_tol=tol)
        assert bool((v[b_ids[hit], n_ids[hit]] == survives).all()), (scale, tol)
        # points landing on other (uncorrupted) pixels keep their validity
        untouched = torch.ones_like(hit)
        for k in torch.nonzero(hit).flatten().tolist():
            same = (b_ids == b_ids[k]) & (rows == rows[k]) & (cols == cols[k])
            untouched &= ~same
        assert bool(v[b_ids[untouched], n_ids[untouched]].all())


def test_dtype_follows_x0(pairs: dict) -> None:
    x0 = _pixels(2, step=8)
    x1_32, v32 = _warp01(pairs, x0)
    p64 = {k: v.double() for k, v in pairs.items() if isinstance(v, torch.Tensor)
           and v.is_floating_point()}
    x1_64, v64 = _warp01(p64, x0.double())
    assert x1_32.dtype == torch.float32 and x1_64.dtype == torch.float64
    assert torch.equal(v32, v64)
    torch.testing.assert_close(x1_32.double()[v32], x1_64[v64], rtol=0, atol=1e-3)


def test_bad_inputs_raise() -> None:
    depth, K, T = _identity_case(torch.float32)
    x0 = torch.zeros(1, 5, 2)
    with pytest.raises(ValueError, match="x0"):
        warp_with_depth(torch.zeros(1, 5, 3), depth, depth, K, K, T)
    with pytest.raises(ValueError, match="depth1"):
        warp_with_depth(x0, depth, depth[0], K, K, T)
    with pytest.raises(ValueError, match="K1"):
        warp_with_depth(x0, depth, depth, K, K[:, :2], T)
    with pytest.raises(ValueError, match="T_0to1"):
        warp_with_depth(x0, depth, depth, K, K, T.expand(2, 4, 4))
    with pytest.raises(ValueError, match="x0.*floating"):
        warp_with_depth(x0.long(), depth, depth, K, K, T)
    with pytest.raises(ValueError, match="depth0.*floating"):
        warp_with_depth(x0, depth.int(), depth, K, K, T)
    with pytest.raises(ValueError, match="depth_tol"):
        warp_with_depth(x0, depth, depth, K, K, T, depth_tol=0.0)
