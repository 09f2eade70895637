"""Ground-truth correspondences of depth-carrying image pairs: valid image-0 pixels warped
through their depth with :func:`twoview.geometry.warp_with_depth`, which also rejects the
occluded ones (used by :class:`twoview.data.supervised.WithGTMatches`).

Conventions as in :mod:`twoview.geometry.warp`: pixel centres at integer coordinates,
``X1 = R X0 + t`` with ``T_0to1 = [[R, t], [0, 1]]``.

Example:
    >>> x0, x1 = gt_matches(RenderedTwoView("test", num_pairs=4)[0], num=512)
"""

from __future__ import annotations

from typing import Any

import numpy as np
import torch

from twoview.geometry import warp_with_depth

__all__ = ["gt_matches"]


def gt_matches(item: dict[str, Any], num: int = 1024, seed: int = 0, depth_tol: float = 1e-2
               ) -> tuple[torch.Tensor, torch.Tensor]:
    """Ground-truth matches of a depth-carrying pair: valid pixels warped, occlusion-checked.

    Samples ``num`` valid pixels of image 0 (without replacement, by ``seed``; in raster
    order), warps them with :func:`twoview.geometry.warp_with_depth` and keeps those that
    land inside image 1 where ``depth1`` agrees with the warped depth within relative
    ``depth_tol``.

    Args:
        item: with ``depth0``, ``depth1`` (H, W), ``K0``, ``K1`` (3, 3), ``T_0to1`` (4, 4),
            optional ``mask0`` (H, W) bool.
        num: pixels sampled in image 0.
        seed: sampling seed.
        depth_tol: relative depth tolerance of the occlusion check (> 0).

    Returns:
        x0, x1: (M, 2) float32 pixel coordinates, M <= num.

    Raises:
        ValueError: on malformed shapes or ``depth_tol <= 0``.
    """
    f64 = torch.float64
    depth0 = torch.as_tensor(item["depth0"])
    valid0 = depth0 > 0
    if item.get("mask0") is not None:
        valid0 &= torch.as_tensor(item["mask0"]).bool()
    idx = torch.nonzero(valid0.ravel()).ravel().numpy()
    rng = np.random.default_rng(seed)
    idx = rng.choice(idx, size=min(int(num), idx.size), replace=False)
    idx.sort()
    w = depth0.shape[-1]
    x0 = torch.from_numpy(np.stack([idx % w, idx // w], 1).astype(np.float64))
    x1, ok = warp_with_depth(
        x0[None], depth0.to(f64)[None], torch.as_tensor(item["depth1"]).to(f64)[None],
        torch.as_tensor(item["K0"]).to(f64)[None], torch.as_tensor(item["K1"]).to(f64)[None],
        torch.as_tensor(item["T_0to1"]).to(f64)[None], depth_tol=depth_tol)
    return x0[ok[0]].float(), x1[0][ok[0]].float()
