"""Rendered two-view pairs: a textured piecewise-planar room seen from two cameras, with depth.

Each pair is a closed box-shaped room (floor, ceiling, back, front and side walls) holding
1-3 yawed boxes standing on the floor; every face is a rectangle textured with a grayscale
image bundled with scikit-image (mirror-tiled at a random texel density, random gain).
Images are rendered by inverse mapping per plane: every pixel's ray is intersected with
every plane, the nearest hit inside its rectangle wins (z-buffer), and the plane's texture
is sampled at the hit's (u, v) with bilinear interpolation (``cv2.remap``). This gives the
image, the depth map (z in the camera frame) and a validity mask, exactly.

Conventions: pixel centres at integer coordinates (``x`` = column, ``y`` = row, as in
OpenCV); camera frame x right, y down, z forward; ``X1 = R X0 + t`` with
``T_0to1 = [[R, t], [0, 1]]``. Pairs are deterministic in ``(split, seed, index)`` through
``np.random.SeedSequence``; no global RNG is touched.

Example:
    >>> ds = RenderedTwoView("test", seed=0, num_pairs=50)
    >>> item = ds[3]
    >>> item["pair_id"], item["image0"].shape, item["depth0"].shape
    ('rendered_test/000003', torch.Size([1, 240, 320]), torch.Size([240, 320]))

The ground-truth correspondences of a pair come from its depth maps
(:func:`twoview.data.depth_matches.gt_matches`).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from functools import lru_cache
from typing import Any

import cv2
import numpy as np
import torch
from torch.utils.data import Dataset

__all__ = [
    "TEXTURE_NAMES",
    "RenderedTwoView",
    "Scene",
    "cast_rays",
    "make_scene",
    "render_view",
    "sample_cameras",
]

TEXTURE_NAMES = ("astronaut", "camera", "coffee", "chelsea", "brick", "grass", "gravel",
                 "rocket", "moon", "text", "coins", "page", "hubble_deep_field",
                 "immunohistochemistry", "clock")
"""scikit-image sample images (bundled, no download) used as textures."""

SPLIT_CODES = {"train": 0, "val": 1, "test": 2}
_NEAR = 1e-3


@lru_cache(maxsize=1)
def _textures() -> tuple[np.ndarray, ...]:
    """The textures: float32 grayscale in [0, 1], contrast-stretched, lightly blurred."""
    import skimage.data

    out = []
    for name in TEXTURE_NAMES:
        im = np.asarray(getattr(skimage.data, name)())
        if im.ndim == 3:
            im = cv2.cvtColor(im[..., :3].astype(np.uint8), cv2.COLOR_RGB2GRAY)
        im = im.astype(np.float32)
        lo, hi = np.percentile(im, (1, 99))
        im = np.clip((im - lo) / max(hi - lo, 1.0), 0.0, 1.0)
        out.append(cv2.GaussianBlur(im, (0, 0), 0.7))
    return tuple(out)


@dataclass
class Scene:
    """Textured rectangles in world coordinates (P planes).

    Attributes:
        origin: (P, 3) one corner of each rectangle.
        axis_u, axis_v: (P, 3) orthonormal in-plane edge directions from ``origin``.
        extent: (P, 2) rectangle side lengths (metres) along ``axis_u``, ``axis_v``.
        texture: (P,) index into :data:`TEXTURE_NAMES`.
        density: (P,) texels per metre.
        offset: (P, 2) texel offset of the rectangle's origin.
        gain: (P, 2) intensity ``gain, bias`` applied to the texture.
    """

    origin: np.ndarray
    axis_u: np.ndarray
    axis_v: np.ndarray
    extent: np.ndarray
    texture: np.ndarray
    density: np.ndarray
    offset: np.ndarray
    gain: np.ndarray

    @property
    def normal(self) -> np.ndarray:
        """(P, 3) unit normals ``axis_u x axis_v``."""
        return np.cross(self.axis_u, self.axis_v)

    def __len__(self) -> int:
        return len(self.origin)


def _rot(axis: np.ndarray, angle: float) -> np.ndarray:
    """(3, 3) rotation by ``angle`` radians about ``axis`` (Rodrigues)."""
    rvec = np.asarray(axis, np.float64) / np.linalg.norm(axis) * angle
    return cv2.Rodrigues(rvec)[0]


def _look_at(center: np.ndarray, target: np.ndarray, roll: float) -> np.ndarray:
    """World-to-camera rotation (3, 3) of a camera at ``center`` looking at ``target``."""
    z = target - center
    z = z / np.linalg.norm(z)
    x = np.cross(np.array([0.0, 1.0, 0.0]), z)  # y is down: x = down x forward = right
    x /= np.linalg.norm(x)
    y = np.cross(z, x)
    R = np.stack([x, y, z])
    return _rot(np.array([0.0, 0.0, 1.0]), roll) @ R


def make_scene(rng: np.random.Generator) -> Scene:
    """A random room with 1-3 boxes; the cameras live near the world origin.

    Room: x in [-wx, wx], y in [-ceil, floor] (y down), z in [-3, depth].
    """
    wx, floor, ceil, depth = rng.uniform(2.0, 3.5), rng.uniform(1.2, 1.6), \
        rng.uniform(1.0, 1.5), rng.uniform(4.5, 7.0)
    z0 = -3.0
    ex, ey, ez = np.eye(3)
    rects = [  # (origin, axis_u, axis_v, extent)
        ((-wx, floor, z0), ex, ez, (2 * wx, depth - z0)),          # floor
        ((-wx, -ceil, z0), ex, ez, (2 * wx, depth - z0)),          # ceiling
        ((-wx, -ceil, depth), ex, ey, (2 * wx, floor + ceil)),     # back wall
        ((-wx, -ceil, z0), ex, ey, (2 * wx, floor + ceil)),        # front wall
        ((-wx, -ceil, z0), ez, ey, (depth - z0, floor + ceil)),    # left wall
        ((wx, -ceil, z0), ez, ey, (depth - z0, floor + ceil)),     # right wall
    ]
    for _ in range(int(rng.integers(1, 4))):
        size = rng.uniform(0.4, 1.2, 3)
        yaw = rng.uniform(-np.pi, np.pi)
        e1 = np.array([np.cos(yaw), 0.0, np.sin(yaw)])
        e3 = np.array([-np.sin(yaw), 0.0, np.cos(yaw)])
        centre = np.array([rng.uniform(-wx + 0.9, wx - 0.9), floor,
                           rng.uniform(2.2, depth - 0.9)])
        c = centre - 0.5 * size[0] * e1 - 0.5 * size[2] * e3 - np.array([0, size[1], 0])
        rects += [
            (c, e1, e3, (size[0], size[2])),                              # top
            (c, e1, ey, (size[0], size[1])),                              # sides
            (c + size[2] * e3, e1, ey, (size[0], size[1])),
            (c, e3, ey, (size[2], size[1])),
            (c + size[0] * e1, e3, ey, (size[2], size[1])),
        ]
    p = len(rects)
    return Scene(
        origin=np.array([r[0] for r in rects], np.float64),
        axis_u=np.array([r[1] for r in rects], np.float64),
        axis_v=np.array([r[2] for r in rects], np.float64),
        extent=np.array([r[3] for r in rects], np.float64),
        texture=rng.integers(0, len(TEXTURE_NAMES), p),
        density=rng.uniform(70.0, 160.0, p),
        offset=rng.uniform(0.0, 512.0, (p, 2)),
        gain=np.stack([rng.uniform(0.55, 1.0, p), rng.uniform(0.0, 0.2, p)], 1),
    )


def cast_rays(scene: Scene, K: np.ndarray, T_w2c: np.ndarray, pixels: np.ndarray
              ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Intersect the rays through ``pixels`` with the scene; nearest valid hit wins.

    Args:
        scene: the planes.
        K: (3, 3) intrinsics; T_w2c: (4, 4) world-to-camera pose.
        pixels: (N, 2) pixel coordinates (x, y), any real values.

    Returns:
        depth: (N,) z of the hit in the camera frame (0: no hit); plane: (N,) int64 index of
        the hit plane (-1: none); uv: (N, 2) in-plane coordinates (metres) of the hit.
    """
    R, t = T_w2c[:3, :3], T_w2c[:3, 3]
    centre = -R.T @ t
    rays = np.concatenate([pixels, np.ones((len(pixels), 1))], 1) @ np.linalg.inv(K).T
    d = rays @ R  # (N, 3) world directions with camera-z component 1: lambda = depth
    n = scene.normal
    rel = scene.origin - centre  # (P, 3)
    nd = d @ n.T  # (N, P)
    with np.errstate(divide="ignore", invalid="ignore"):
        lam = np.einsum("pk,pk->p", n, rel) / nd
    s = lam * (d @ scene.axis_u.T) - np.einsum("pk,pk->p", scene.axis_u, rel)
    v = lam * (d @ scene.axis_v.T) - np.einsum("pk,pk->p", scene.axis_v, rel)
    ok = (np.abs(nd) > 1e-9) & (lam > _NEAR) & (s >= 0) & (s <= scene.extent[:, 0]) \
        & (v >= 0) & (v <= scene.extent[:, 1])
    lam = np.where(ok, lam, np.inf)
    plane = np.argmin(lam, 1)
    rows = np.arange(len(pixels))
    depth = lam[rows, plane]
    hit = np.isfinite(depth)
    uv = np.stack([s[rows, plane], v[rows, plane]], 1)
    return np.where(hit, depth, 0.0), np.where(hit, plane, -1), np.where(hit[:, None], uv, 0.0)


def render_view(scene: Scene, K: np.ndarray, T_w2c: np.ndarray, image_size: Sequence[int]
                ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Render one view by inverse mapping per plane.

    Args:
        scene: the planes; K: (3, 3); T_w2c: (4, 4) world-to-camera; image_size: (H, W).

    Returns:
        image: (H, W) float32 in [0, 1]; depth: (H, W) float32 metres (0 where invalid);
        mask: (H, W) bool, True where a plane was hit.
    """
    h, w = int(image_size[0]), int(image_size[1])
    ys, xs = np.mgrid[0:h, 0:w]
    pixels = np.stack([xs.ravel(), ys.ravel()], 1).astype(np.float64)
    depth, plane, uv = cast_rays(scene, K, T_w2c, pixels)
    image = np.zeros(h * w, np.float32)
    textures = _textures()
    for p in np.unique(plane[plane >= 0]):
        sel = np.flatnonzero(plane == p)
        tex_xy = np.zeros((-(-sel.size // 256) * 256, 2), np.float32)  # remap: < 32767 rows
        tex_xy[:sel.size] = uv[sel] * scene.density[p] + scene.offset[p]
        maps = tex_xy.reshape(-1, 256, 2)
        vals = cv2.remap(textures[scene.texture[p]], maps[..., 0], maps[..., 1],
                         cv2.INTER_LINEAR, borderMode=cv2.BORDER_REFLECT_101)
        image[sel] = scene.gain[p, 0] * vals.ravel()[:sel.size] + scene.gain[p, 1]
    image = np.clip(image, 0.0, 1.0).reshape(h, w)
    return image, depth.astype(np.float32).reshape(h, w), (plane >= 0).reshape(h, w)


def sample_cameras(rng: np.random.Generator, image_size: Sequence[int],
                   max_rotation_deg: float = 20.0, baseline: tuple[float, float] = (0.1, 0.8)
                   ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Two cameras near the world origin looking into the room.

    Returns:
        K0, K1: (3, 3); T0, T1: (4, 4) world-to-camera poses, with relative rotation at most
        ``max_rotation_deg`` and baseline length in ``baseline`` (metres).
    """
    h, w = int(image_size[0]), int(image_size[1])
    f = rng.uniform(0.8, 1.1) * w
    K0 = np.array([[f, 0, (w - 1) / 2 + rng.uniform(-3, 3)],
                   [0, f, (h - 1) / 2 + rng.uniform(-3, 3)], [0, 0, 1]])
    K1 = K0.copy()
    K1[:2, :2] *= rng.uniform(0.95, 1.05)
    c0 = np.array([rng.uniform(-0.5, 0.5), rng.uniform(-0.3, 0.3), rng.uniform(-1.0, -0.5)])
    target = np.array([rng.uniform(-1.0, 1.0), rng.uniform(-0.3, 0.6), rng.uniform(3.0, 5.0)])
    R0 = _look_at(c0, target, rng.uniform(-0.08, 0.08))
    while True:
        direction = rng.normal(size=3) * np.array([1.0, 0.4, 0.6])
        c1 = c0 + rng.uniform(*baseline) * direction / np.linalg.norm(direction)
        tgt1 = target + rng.uniform(-0.4, 0.4, 3)
        R1 = _rot(rng.normal(size=3), np.deg2rad(rng.uniform(0, 6))) \
            @ _look_at(c1, tgt1, rng.uniform(-0.08, 0.08))
        cos = np.clip((np.trace(R1 @ R0.T) - 1) / 2, -1, 1)
        if np.rad2deg(np.arccos(cos)) <= max_rotation_deg:
            break
    poses = []
    for R, c in ((R0, c0), (R1, c1)):
        T = np.eye(4)
        T[:3, :3], T[:3, 3] = R, -R @ c
        poses.append(T)
    return K0, K1, poses[0], poses[1]


class RenderedTwoView(Dataset):
    """Synthetic image pairs with exact depth: rendered textured rooms (module docstring).

    Args:
        split: ``"train"``, ``"val"`` or ``"test"`` (separate random streams).
        seed: base seed; item ``i`` depends only on ``(split, seed, i)``.
        num_pairs: dataset length.
        image_size: (H, W) of the rendered images.
        max_rotation_deg: largest relative rotation between the two cameras.
        baseline: (min, max) baseline length in metres.
        noise_std: std of Gaussian pixel noise added to the images (0: none).
        name: benchmark name reported by :func:`twoview.evaluation.evaluate`.

    Each item (H, W = ``image_size``): ``image0``, ``image1``: (1, H, W) float32 in [0, 1];
    ``depth0``, ``depth1``: (H, W) float32 metres (0 where invalid); ``mask0``, ``mask1``:
    (H, W) bool; ``K0``, ``K1``: (3, 3) float32; ``T_0to1``, ``T_1to0``: (4, 4) float32;
    ``image_size``: (2,) int64; ``pair_id``: str, e.g. ``"rendered_train/000003"``.
    """

    def __init__(self, split: str = "train", seed: int = 0, num_pairs: int = 1000,
                 image_size: Sequence[int] = (240, 320), max_rotation_deg: float = 20.0,
                 baseline: Sequence[float] = (0.1, 0.8), noise_std: float = 0.0,
                 name: str = "rendered") -> None:
        super().__init__()
        if split not in SPLIT_CODES:
            raise ValueError(f"split must be one of {tuple(SPLIT_CODES)}, got {split!r}")
        if int(num_pairs) < 0:
            raise ValueError(f"num_pairs must be >= 0, got {num_pairs}")
        self.split, self.seed, self.num_pairs = split, int(seed), int(num_pairs)
        self.image_size = (int(image_size[0]), int(image_size[1]))
        self.max_rotation_deg = float(max_rotation_deg)
        self.baseline = (float(baseline[0]), float(baseline[1]))
        self.noise_std = float(noise_std)
        self.name = name

    def __len__(self) -> int:
        return self.num_pairs

    def rng(self, index: int) -> np.random.Generator:
        """The generator of item ``index`` (fresh each call)."""
        ss = np.random.SeedSequence([self.seed, SPLIT_CODES[self.split], int(index)])
        return np.random.default_rng(ss)

    def scene(self, index: int) -> tuple[Scene, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """The scene and cameras of item ``index``: ``(scene, K0, K1, T0_w2c, T1_w2c)``."""
        rng = self.rng(index)
        scene = make_scene(rng)
        return (scene, *sample_cameras(rng, self.image_size, self.max_rotation_deg,
                                       self.baseline))

    def __getitem__(self, index: int) -> dict[str, Any]:
        index = int(index)
        if not 0 <= index < len(self):
            raise IndexError(f"index {index} out of range for {len(self)} pairs")
        scene, K0, K1, T0, T1 = self.scene(index)
        noise_rng = np.random.default_rng(
            np.random.SeedSequence([self.seed, SPLIT_CODES[self.split], index, 1]))
        item: dict[str, Any] = {}
        for view, (K, T) in enumerate(((K0, T0), (K1, T1))):
            image, depth, mask = render_view(scene, K, T, self.image_size)
            if self.noise_std > 0:
                image = np.clip(image + noise_rng.normal(0, self.noise_std, image.shape), 0, 1)
            item[f"image{view}"] = torch.from_numpy(image.astype(np.float32))[None]
            item[f"depth{view}"] = torch.from_numpy(depth)
            item[f"mask{view}"] = torch.from_numpy(mask)
            item[f"K{view}"] = torch.as_tensor(K, dtype=torch.float32)
        T01 = T1 @ np.linalg.inv(T0)
        item["T_0to1"] = torch.as_tensor(T01, dtype=torch.float32)
        item["T_1to0"] = torch.as_tensor(np.linalg.inv(T01), dtype=torch.float32)
        item["image_size"] = torch.tensor(self.image_size, dtype=torch.int64)
        item["pair_id"] = f"rendered_{self.split}/{index:06d}"
        return item

    def __repr__(self) -> str:
        return (f"RenderedTwoView(split={self.split!r}, seed={self.seed}, "
                f"num_pairs={self.num_pairs}, image_size={self.image_size})")
