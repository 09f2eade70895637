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

from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np
import torch
from torch.utils.data import Dataset

from twoview.data.rendered_cameras import sample_intrinsics, sample_orbit_cameras
from twoview.data.rendered_hard import (
    Hardness,
    add_box_copies,
    add_occluders,
    degrade,
    harden_faces,
    sample_light,
)
from twoview.data.rendered_scene import (
    ROOM_PLANES,
    TEXTURE_NAMES,
    Scene,
    _look_at,
    _rot,
    cast_rays,
    make_scene,
    render_view,
    texture_indices,
)
from twoview.errors import UsageError

__all__ = [
    "Hardness",
    "ROOM_PLANES",
    "TEXTURE_NAMES",
    "RenderedTwoView",
    "Scene",
    "cast_rays",
    "make_scene",
    "render_view",
    "sample_cameras",
    "sample_orbit_cameras",
    "texture_indices",
]

SPLIT_CODES = {"train": 0, "val": 1, "test": 2}


def sample_cameras(rng: np.random.Generator, image_size: Sequence[int],
                   max_rotation_deg: float = 20.0, baseline: tuple[float, float] = (0.1, 0.8)
                   ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Two cameras near the world origin looking into the room.

    Returns:
        K0, K1: (3, 3); T0, T1: (4, 4) world-to-camera poses, with relative rotation at most
        ``max_rotation_deg`` and baseline length in ``baseline`` (metres).
    """
    K0, K1 = sample_intrinsics(rng, image_size)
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
        name: benchmark name reported by :func:`twoview.evaluation.evaluate`.
        rotation_deg: (min, max) relative rotation in degrees: camera 1 orbits the point
            camera 0 looks at (:func:`~twoview.data.rendered_cameras.sample_orbit_cameras`;
            ``max_rotation_deg`` and ``baseline`` are then unused); None: the near-camera
            sampling of :func:`sample_cameras`.
        textures: names from :data:`TEXTURE_NAMES` the faces draw from (None: all), e.g.
            disjoint lists for the training and the test split.
        hardness: the conditions that make real matchers fail
            (:class:`~twoview.data.rendered_hard.Hardness`, or its fields as a mapping):
            repeated structure, low texture, illumination change, blur, noise, JPEG, scale
            change and occluders. None or neutral: the plain rooms, pair for pair.

    Each item (H, W = ``image_size``): ``image0``, ``image1``: (1, H, W) float32 in [0, 1];
    ``depth0``, ``depth1``: (H, W) float32 metres (0 where invalid); ``mask0``, ``mask1``:
    (H, W) bool; ``K0``, ``K1``: (3, 3) float32; ``T_0to1``, ``T_1to0``: (4, 4) float32;
    ``image_size``: (2,) int64; ``pair_id``: str, e.g. ``"rendered_train/000003"``.
    """

    def __init__(self, split: str = "train", seed: int = 0, num_pairs: int = 1000,
                 image_size: Sequence[int] = (240, 320), max_rotation_deg: float = 20.0,
                 baseline: Sequence[float] = (0.1, 0.8), name: str = "rendered",
                 rotation_deg: Sequence[float] | None = None,
                 textures: Sequence[str] | None = None,
                 hardness: Hardness | Mapping[str, Any] | None = None) -> None:
        super().__init__()
        if split not in SPLIT_CODES:
            raise UsageError(f"split must be one of {tuple(SPLIT_CODES)}, got {split!r}")
        if int(num_pairs) < 0:
            raise UsageError(f"num_pairs must be >= 0, got {num_pairs}")
        self.split, self.seed, self.num_pairs = split, int(seed), int(num_pairs)
        self.image_size = (int(image_size[0]), int(image_size[1]))
        self.max_rotation_deg = float(max_rotation_deg)
        self.baseline = (float(baseline[0]), float(baseline[1]))
        self.name = name
        self.rotation_deg = None if rotation_deg is None else (float(rotation_deg[0]),
                                                               float(rotation_deg[1]))
        if self.rotation_deg is not None and not 0 <= self.rotation_deg[0] \
                <= self.rotation_deg[1] <= 90:
            raise UsageError(f"rotation_deg must satisfy 0 <= min <= max <= 90, got "
                             f"{list(self.rotation_deg)}")
        self.textures = None if textures is None else tuple(str(t) for t in textures)
        self._texture_ids = texture_indices(self.textures)
        if hardness is not None and not isinstance(hardness, Hardness):
            try:
                hardness = Hardness(**dict(hardness))
            except TypeError as err:
                raise UsageError(f"hardness: {err}") from err
        self.hardness = None if hardness is None or hardness.neutral else hardness
        self._distance_ratio = (self.hardness or Hardness()).distance_ratio
        if self.rotation_deg is None and self._distance_ratio != Hardness().distance_ratio:
            raise UsageError("hardness.distance_ratio needs the orbit cameras (rotation_deg)")

    def __len__(self) -> int:
        return self.num_pairs

    def rng(self, index: int) -> np.random.Generator:
        """The generator of item ``index`` (fresh each call)."""
        ss = np.random.SeedSequence([self.seed, SPLIT_CODES[self.split], int(index)])
        return np.random.default_rng(ss)

    def hardness_rng(self, index: int) -> np.random.Generator:
        """The generator of item ``index``'s hardness draws, apart from :meth:`rng`'s."""
        return np.random.default_rng(
            np.random.SeedSequence([self.seed, SPLIT_CODES[self.split], int(index), 1]))

    def scene(self, index: int, hardness_rng: np.random.Generator | None = None
              ) -> tuple[Scene, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """The scene and cameras of item ``index``: ``(scene, K0, K1, T0_w2c, T1_w2c)``.

        With a hardness, its geometry draws come from ``hardness_rng`` (default: a fresh
        :meth:`hardness_rng`); pass one to continue drawing from it afterwards."""
        rng = self.rng(index)
        scene = make_scene(rng, None if self.textures is None else self._texture_ids)
        hard = self.hardness
        if hard is not None:
            if hardness_rng is None:
                hardness_rng = self.hardness_rng(index)
            scene = add_box_copies(harden_faces(scene, hard, hardness_rng), hard, hardness_rng)
        if self.rotation_deg is not None:
            K0, K1, T0, T1 = sample_orbit_cameras(rng, scene, self.image_size, self.rotation_deg,
                                                  distance_ratio=self._distance_ratio)
        else:
            K0, K1, T0, T1 = sample_cameras(rng, self.image_size, self.max_rotation_deg,
                                            self.baseline)
        if hard is not None:
            scene = add_occluders(scene, (T0, T1), (K0, K1), self.image_size, hard,
                                  hardness_rng, self._texture_ids)
        return scene, K0, K1, T0, T1

    def __getitem__(self, index: int) -> dict[str, Any]:
        index = int(index)
        if not 0 <= index < len(self):
            raise IndexError(f"index {index} out of range for {len(self)} pairs")
        hard_rng = self.hardness_rng(index)
        scene, K0, K1, T0, T1 = self.scene(index, hard_rng)
        lights = None if self.hardness is None else sample_light(scene, self.hardness, hard_rng)
        item: dict[str, Any] = {}
        for view, (K, T) in enumerate(((K0, T0), (K1, T1))):
            image, depth, mask = render_view(scene, K, T, self.image_size,
                                             None if lights is None else lights[view])
            if self.hardness is not None:
                image = degrade(image, self.hardness, hard_rng)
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
        extra = "" if self.rotation_deg is None else f", rotation_deg={self.rotation_deg}"
        extra += "" if self.textures is None else f", textures={list(self.textures)}"
        extra += "" if self.hardness is None else f", hardness={self.hardness.as_dict()}"
        return (f"RenderedTwoView(split={self.split!r}, seed={self.seed}, "
                f"num_pairs={self.num_pairs}, image_size={self.image_size}{extra})")
