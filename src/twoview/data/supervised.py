"""Ground-truth matches for image-pair datasets: what the Sampson term of L_twg reads.

:class:`WithGTMatches` adds ``x0_gt``, ``x1_gt`` (V, 2) to every item of an image-pair
dataset (``image0``, ``image1``, ``K0``, ``K1``, ``T_0to1``, optional ``depth0`` /
``depth1`` / ``mask0``), so the same :class:`twoview.losses.TwoViewLoss` trains on rendered,
MegaDepth and ScanNet pairs as on the synthetic ones.

Where depth is available, the GT matches are real surface points: valid image-0 pixels
warped through the depth and kept only if the occlusion check against ``depth1`` passes
(:func:`twoview.data.depth_matches.gt_matches`). Pairs without depth, or with fewer than
``min_depth_matches`` surviving points, get *virtual* correspondences instead: image-0
pixels back-projected at random depths and projected into image 1, exact for the GT pose
(the epipolar term only needs points consistent with F_gt, not visible ones). V is fixed
(``num``; drawn with replacement when fewer exist), so items collate without masks.
"""

from __future__ import annotations

from typing import Any

import numpy as np
import torch
from torch.utils.data import Dataset

from twoview.data.depth_matches import gt_matches
from twoview.data.rendered import SPLIT_CODES
from twoview.errors import UsageError
from twoview.geometry.warp import warp_points

__all__ = ["WithGTMatches", "virtual_matches"]


def virtual_matches(
    K0: Any, K1: Any, T_0to1: Any, image_hw: tuple[int, int], num: int,
    rng: np.random.Generator, depth_range: tuple[float, float] = (1.0, 10.0),
) -> tuple[torch.Tensor, torch.Tensor]:
    """Exact correspondences of the GT pose, at random pixels and depths.

    Args:
        K0, K1: (3, 3) intrinsics; T_0to1: (4, 4) pose (X1 = R X0 + t).
        image_hw: (H, W) of image 0; pixels are drawn uniformly inside it.
        num: number V of correspondences.
        rng: numpy generator (deterministic per pair).
        depth_range: depths in camera 0, log-uniform; points behind camera 1 are redrawn.

    Returns:
        x0, x1: (V, 2) float32 pixels with x1^T F_gt x0 = 0 exactly (up to rounding).
    """
    f64 = torch.float64
    K0, K1, T = (torch.as_tensor(np.asarray(m, np.float64))[None] for m in (K0, K1, T_0to1))
    h, w = image_hw
    out0, out1 = [], []
    have = 0
    for _ in range(20):
        x = np.stack([rng.uniform(0, w - 1, 2 * num), rng.uniform(0, h - 1, 2 * num)], 1)
        z = np.exp(rng.uniform(np.log(depth_range[0]), np.log(depth_range[1]), 2 * num))
        x1, z1 = warp_points(torch.from_numpy(x)[None], torch.from_numpy(z).to(f64)[None],
                             K0, K1, T)
        ok = (z1[0] > 1e-3).numpy()
        out0.append(x[ok])
        out1.append(x1[0].numpy()[ok])
        have += int(ok.sum())
        if have >= num:
            break
    x0 = np.concatenate(out0)[:num]
    x1 = np.concatenate(out1)[:num]
    if len(x0) < num:
        raise ValueError("virtual_matches: the GT pose puts almost every point behind camera 1")
    return torch.from_numpy(x0).float(), torch.from_numpy(x1).float()


class WithGTMatches(Dataset):
    """An image-pair dataset whose items also carry ``x0_gt``, ``x1_gt`` (V, 2) float32.

    Args:
        dataset: indexable image-pair dataset (module docstring).
        num: V, the number of GT matches per pair.
        min_depth_matches: fewer depth-verified matches than this falls back to virtual ones.
        depth_tol: relative depth tolerance of the occlusion check.
        seed: sampling seed; item ``i`` depends only on ``(seed, i)``.

    Items gain ``gt_source``: ``"depth"`` or ``"virtual"``.
    """

    def __init__(self, dataset: Any, num: int = 1024, min_depth_matches: int = 64,
                 depth_tol: float = 0.05, seed: int = 0) -> None:
        super().__init__()
        if int(num) < 8:
            raise UsageError(f"num must be >= 8 (the 8-point minimum), got {num}")
        self.dataset = dataset
        self.num = int(num)
        self.min_depth_matches = int(min_depth_matches)
        self.depth_tol = float(depth_tol)
        self.seed = int(seed)
        self.name = str(getattr(dataset, "name", type(dataset).__name__))

    def __len__(self) -> int:
        return len(self.dataset)

    def __getitem__(self, index: int) -> dict[str, Any]:
        item = dict(self.dataset[index])
        split = SPLIT_CODES.get(str(getattr(self.dataset, "split", "")), 9)
        rng = np.random.default_rng(np.random.SeedSequence([self.seed, split, int(index), 7]))
        x0 = x1 = None
        source = "virtual"
        if item.get("depth0") is not None and item.get("depth1") is not None:
            x0, x1 = gt_matches(item, num=4 * self.num, seed=int(rng.integers(2**31)),
                                depth_tol=self.depth_tol)
            if len(x0) >= self.min_depth_matches:
                pick = rng.choice(len(x0), size=self.num, replace=len(x0) < self.num)
                x0, x1 = x0[torch.from_numpy(pick)], x1[torch.from_numpy(pick)]
                source = "depth"
            else:
                x0 = x1 = None
        if x0 is None:
            h, w = (int(s) for s in torch.as_tensor(item["image0"]).shape[-2:])
            x0, x1 = virtual_matches(item["K0"], item["K1"], item["T_0to1"], (h, w),
                                     self.num, rng)
        item["x0_gt"], item["x1_gt"] = x0, x1
        item["gt_source"] = source
        return item

    def __repr__(self) -> str:
        return f"WithGTMatches({self.dataset!r}, num={self.num})"
