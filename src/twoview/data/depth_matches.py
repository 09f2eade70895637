"""Ground-truth correspondences of depth-carrying image pairs: depth warping with an
occlusion check (used by :class:`twoview.data.RenderedTwoView` and the training data).

Conventions as in :mod:`twoview.data.rendered`: pixel centres at integer coordinates,
``X1 = R X0 + t`` with ``T_0to1 = [[R, t], [0, 1]]``.
"""

from __future__ import annotations

from typing import Any

import numpy as np
import torch

__all__ = ["gt_matches", "warp_points"]

_NEAR = 1e-3


def _sample_bilinear(depth: torch.Tensor, xy: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """Bilinear depth at (N, 2) points of an (H, W) map; valid where all 4 taps are > 0."""
    h, w = depth.shape
    x, y = xy[:, 0], xy[:, 1]
    inside = (x >= 0) & (y >= 0) & (x <= w - 1) & (y <= h - 1)
    x = x.clamp(0, w - 1)
    y = y.clamp(0, h - 1)
    x0 = x.floor().long().clamp(max=w - 2) if w > 1 else x.floor().long()
    y0 = y.floor().long().clamp(max=h - 2) if h > 1 else y.floor().long()
    ax, ay = x - x0, y - y0
    taps = [depth[y0, x0], depth[y0, x0 + 1], depth[y0 + 1, x0], depth[y0 + 1, x0 + 1]]
    val = ((1 - ay) * ((1 - ax) * taps[0] + ax * taps[1])
           + ay * ((1 - ax) * taps[2] + ax * taps[3]))
    valid = inside & torch.stack(taps).gt(0).all(0)
    return torch.where(valid, val, torch.zeros_like(val)), valid


def warp_points(x0: Any, depth0: Any, K0: Any, K1: Any, T_0to1: Any) -> tuple[Any, Any]:
    """Warp image-0 pixels into image 1 through their depth: the GT correspondence.

    ``X0 = depth * K0^-1 [x0, 1]``, ``X1 = R X0 + t``, ``x1 = pi(K1 X1)``.

    Args:
        x0: (N, 2) pixels (x, y) of image 0 (numpy or torch).
        depth0: (N,) depths of those pixels, or the (H, W) depth map of image 0, read at the
            nearest pixel of each ``x0``.
        K0, K1: (3, 3) intrinsics; T_0to1: (4, 4) pose.

    Returns:
        x1: (N, 2) pixels in image 1 (NaN where depth0 <= 0 or the point is behind camera 1);
        depth_in_1: (N,) z of the point in camera 1 (0 where invalid). Same type as ``x0``
        (float64 for numpy input, float32 torch otherwise).
    """
    as_np = isinstance(x0, np.ndarray)
    dt = torch.float64
    x = torch.as_tensor(np.asarray(x0) if as_np else x0).to(dt)
    d = torch.as_tensor(np.asarray(depth0) if isinstance(depth0, np.ndarray) else depth0).to(dt)
    K0, K1, T = (torch.as_tensor(np.asarray(m) if isinstance(m, np.ndarray) else m).to(dt)
                 for m in (K0, K1, T_0to1))
    if d.ndim == 2 and d.shape != x.shape:
        h, w = d.shape
        cols = x[:, 0].round().long().clamp(0, w - 1)
        rows = x[:, 1].round().long().clamp(0, h - 1)
        d = d[rows, cols]
    hom = torch.cat([x, torch.ones_like(x[:, :1])], 1)
    X0 = (hom @ torch.linalg.inv(K0).T) * d[:, None]
    X1 = X0 @ T[:3, :3].T + T[:3, 3]
    z1 = X1[:, 2]
    valid = (d > 0) & (z1 > _NEAR)
    p = X1 @ K1.T
    x1 = p[:, :2] / p[:, 2:].clamp(min=_NEAR)
    x1 = torch.where(valid[:, None], x1, torch.full_like(x1, float("nan")))
    z1 = torch.where(valid, z1, torch.zeros_like(z1))
    if as_np:
        return x1.numpy(), z1.numpy()
    return x1.float(), z1.float()


def gt_matches(item: dict[str, Any], num: int = 1024, seed: int = 0, depth_tol: float = 1e-2
               ) -> tuple[torch.Tensor, torch.Tensor]:
    """Ground-truth matches of a depth-carrying pair: valid pixels warped, occlusion-checked.

    Samples ``num`` valid pixels of image 0 (without replacement, by ``seed``), warps them
    with :func:`warp_points` and keeps those landing inside image 1 whose warped depth agrees
    with ``depth1`` (bilinear, all four taps valid) within relative ``depth_tol``.

    Args:
        item: with ``depth0``, ``depth1`` (H, W), ``K0``, ``K1``, ``T_0to1``, optional
            ``mask0``.
        num: pixels sampled in image 0.
        seed: sampling seed.
        depth_tol: relative depth tolerance of the occlusion check.

    Returns:
        x0, x1: (M, 2) float32 pixel coordinates, M <= num.
    """
    depth0 = torch.as_tensor(item["depth0"]).float()
    depth1 = torch.as_tensor(item["depth1"]).double()
    valid0 = depth0 > 0
    if item.get("mask0") is not None:
        valid0 &= torch.as_tensor(item["mask0"]).bool()
    idx = torch.nonzero(valid0.ravel()).ravel().numpy()
    rng = np.random.default_rng(seed)
    idx = rng.choice(idx, size=min(int(num), idx.size), replace=False)
    idx.sort()
    w = depth0.shape[1]
    x0 = torch.from_numpy(np.stack([idx % w, idx // w], 1).astype(np.float64))
    x1, z1 = warp_points(x0, depth0.double().ravel()[torch.from_numpy(idx)], item["K0"],
                         item["K1"], item["T_0to1"])
    finite = torch.isfinite(x1).all(1)
    read, ok = _sample_bilinear(depth1, torch.nan_to_num(x1.double(), nan=-1.0))
    ok &= finite & ((read - z1.double()).abs() <= depth_tol * z1.double())
    return x0[ok].float(), x1[ok].float()
