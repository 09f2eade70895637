"""ScanNet image pairs in LoFTR's layout: the ScanNet-1500 test set and training scenes.

Index files (layout in data/README.md):

* pair index ``.npz``: ``name`` (P, 4) ``[scene, sub, frame0, frame1]``; the ScanNet-1500
  ``test.npz`` adds ``rel_pose`` (P, 12), the row-major 3x4 ``[R|t]`` of T_0to1; a training
  scene's ``scene_data/train/<scene>.npz`` may add an overlap ``score`` (P,).
* ``intrinsics.npz``: one 3x3 K per scene key ``"scene{scene:04d}_{sub:02d}"``, valid at
  640x480.

Images are ``<root>/<image_dir>/scene{scene:04d}_{sub:02d}/color/{frame}.jpg``
(``image_dir="scannet_test_1500"`` for the test set, empty for training), read as grayscale
and resized to ``image_size`` at load time. Training mode reads
``.../depth/{frame}.png`` (16-bit millimetres, returned in metres) and ``.../pose/{frame}.txt``
(4x4 camera-to-world), with ``T_0to1 = inv(T1_c2w) @ T0_c2w``.

Example:
    >>> ds = ScanNet1500("data/scannet/test", "data/index/scannet_test_1500")
    >>> ds[0]["image0"].shape
    torch.Size([1, 480, 640])
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import Any

import cv2
import numpy as np
import torch
from torch.utils.data import Dataset

from twoview.data.images import (
    check_file,
    image_to_tensor,
    read_gray,
    read_image,
    resize_depth,
    resize_gray,
    resolve_benchmark_dirs,
    resolve_root,
    scale_intrinsics,
)
from twoview.errors import UsageError

__all__ = [
    "INTRINSICS_SIZE",
    "ScanNet1500",
    "ScanNetDataset",
    "read_scannet_depth",
    "read_scannet_pose",
    "relative_pose_c2w",
    "scene_key",
]

INTRINSICS_SIZE = (480, 640)
"""(H, W) at which ``intrinsics.npz`` is valid."""

MODES = ("test", "train")


def scene_key(scene: int, sub: int) -> str:
    """ScanNet scene name, e.g. ``scene_key(711, 0) == "scene0711_00"``."""
    return f"scene{int(scene):04d}_{int(sub):02d}"


def read_scannet_pose(path: str | Path) -> np.ndarray:
    """A ScanNet ``pose/*.txt`` file: the 4x4 camera-to-world matrix.

    Returns:
        (4, 4) float64; may be non-finite (ScanNet marks lost tracking with ``-inf``).

    Raises:
        FileNotFoundError: when the file is absent.
        ValueError: when it does not hold 16 numbers.
    """
    path = check_file(Path(path), "ScanNet pose file")
    pose = np.loadtxt(path, dtype=np.float64)
    if pose.size != 16:
        raise UsageError(f"{path}: expected a 4x4 pose, got shape {pose.shape}")
    return pose.reshape(4, 4)


def read_scannet_depth(path: str | Path) -> np.ndarray:
    """A ScanNet ``depth/*.png`` file (16-bit millimetres) in metres.

    Returns:
        (H, W) float32 depth in metres; 0 where unknown.

    Raises:
        FileNotFoundError: when the file is absent or unreadable.
    """
    depth = read_image(path, cv2.IMREAD_UNCHANGED, "ScanNet depth")
    return depth.astype(np.float32) / 1000.0


def relative_pose_c2w(T0_c2w: np.ndarray, T1_c2w: np.ndarray) -> np.ndarray:
    """T_0to1 from camera-to-world poses: ``inv(T1_c2w) @ T0_c2w``. Shapes (4, 4)."""
    return np.linalg.inv(T1_c2w) @ T0_c2w


def _load_index(path: Path) -> dict[str, np.ndarray]:
    path = check_file(path, "ScanNet pair index")
    with np.load(path) as data:
        if "name" not in data.files:
            raise UsageError(f"{path}: a ScanNet pair index needs a 'name' array, has "
                             f"{data.files}")
        out = {k: np.asarray(data[k]) for k in data.files}
    names = out["name"]
    if names.ndim != 2 or names.shape[1] != 4:
        raise UsageError(f"{path}: 'name' must be (P, 4), got {names.shape}")
    if "rel_pose" in out and out["rel_pose"].shape != (names.shape[0], 12):
        raise UsageError(f"{path}: 'rel_pose' must be ({names.shape[0]}, 12), "
                         f"got {out['rel_pose'].shape}")
    return out


class ScanNetDataset(Dataset):
    """ScanNet image pairs (LoFTR layout), in test or training mode.

    Args:
        root: dataset root; image, depth and pose paths are relative to it.
        index: one pair-index ``.npz`` or a sequence of them (e.g. one per training scene).
        intrinsics: the ``intrinsics.npz`` file.
        mode: ``"test"`` takes T_0to1 from the index's ``rel_pose`` (required) and loads no
            depth; ``"train"`` computes T_0to1 from the ``pose/*.txt`` files and loads depth.
        image_dir: folder under ``root`` holding the scene folders (``"scannet_test_1500"``
            for the test set, ``""`` for training).
        image_size: (H, W) the images are resized to; K is rescaled from 640x480 when it
            differs.
        load_depth: load depths (None: only in training mode).
        min_overlap_score: drop pairs whose index ``score`` is below this (needs ``score``).
        name: benchmark name reported by :func:`twoview.evaluation.evaluate`.

    Raises:
        FileNotFoundError: missing root or index file (the message points to data/README.md).
        ValueError: malformed index, unknown mode, or a test index without ``rel_pose``.

    Each item (H, W = ``image_size``):
        ``image0``, ``image1``: (1, H, W) float32 grayscale in [0, 1]; ``K0``, ``K1``: (3, 3)
        float32 at (H, W); ``T_0to1``, ``T_1to0``: (4, 4) float32; ``scale0``, ``scale1``:
        (2,) float32 ``[w_orig / W, h_orig / H]``; ``image_size``: (2,) int64 ``(H, W)``;
        ``pair_id``: str ``"scene0711_00_1680_1995"``; with depth, ``depth0``, ``depth1``:
        (H, W) float32 metres.
    """

    def __init__(
        self,
        root: str | Path | None,
        index: str | Path | Sequence[str | Path],
        intrinsics: str | Path,
        *,
        mode: str = "test",
        image_dir: str = "",
        image_size: Sequence[int] = INTRINSICS_SIZE,
        load_depth: bool | None = None,
        min_overlap_score: float | None = None,
        name: str = "scannet",
    ) -> None:
        super().__init__()
        if mode not in MODES:
            raise UsageError(f"mode must be one of {MODES}, got {mode!r}")
        self.root = resolve_root(root, f"{name} dataset root")
        self.mode = mode
        self.name = name
        self.image_dir = str(image_dir or "")
        self.image_size = (int(image_size[0]), int(image_size[1]))
        self.load_depth = (mode == "train") if load_depth is None else bool(load_depth)
        paths = [index] if isinstance(index, str | Path) else list(index)
        if not paths:
            raise UsageError("ScanNetDataset: no index file given")
        parts = [_load_index(Path(p)) for p in paths]
        self.names = np.concatenate([p["name"] for p in parts]).astype(np.int64)
        keep = np.ones(len(self.names), dtype=bool)
        if mode == "test":
            if not all("rel_pose" in p for p in parts):
                raise UsageError("ScanNetDataset(mode='test') needs 'rel_pose' in every index")
            self.rel_pose = np.concatenate([p["rel_pose"] for p in parts]).astype(np.float64)
        else:
            self.rel_pose = None
        if min_overlap_score is not None:
            if not all("score" in p for p in parts):
                raise UsageError("min_overlap_score needs a 'score' array in every index")
            keep &= np.concatenate([p["score"] for p in parts]) >= float(min_overlap_score)
        self._rows = np.flatnonzero(keep)
        intr = check_file(Path(intrinsics), "ScanNet intrinsics.npz")
        with np.load(intr) as data:
            self.intrinsics = {k: np.asarray(data[k], dtype=np.float64).reshape(3, 3)
                               for k in data.files}
        missing = sorted({scene_key(s, u) for s, u, _, _ in self.names[self._rows]}
                         - set(self.intrinsics))
        if missing:
            raise UsageError(f"{intr}: no intrinsics for scenes {missing[:5]}")
        h, w = self.image_size
        self._k_scale = (INTRINSICS_SIZE[1] / w, INTRINSICS_SIZE[0] / h)

    def __len__(self) -> int:
        return int(self._rows.size)

    def scene_dir(self, scene: int, sub: int) -> Path:
        """Folder of one scene: ``<root>/<image_dir>/sceneXXXX_YY``."""
        return self.root / self.image_dir / scene_key(scene, sub)

    def _image(self, folder: Path, frame: int) -> tuple[torch.Tensor, np.ndarray]:
        image = read_gray(folder / "color" / f"{frame}.jpg")
        h0, w0 = image.shape
        h, w = self.image_size
        scale = np.array([w0 / w, h0 / h], dtype=np.float32)
        return image_to_tensor(resize_gray(image, (w, h))), scale

    def _depth(self, folder: Path, frame: int, scale: np.ndarray) -> torch.Tensor:
        path = folder / "depth" / f"{frame}.png"
        depth = read_scannet_depth(path)
        h, w = self.image_size
        # the export's depth is 640x480 and its colour 1296x968: the same aspect, not size
        color_hw = (round(float(scale[1]) * h), round(float(scale[0]) * w))
        if abs(depth.shape[1] * color_hw[0] / (depth.shape[0] * color_hw[1]) - 1.0) > 0.02:
            raise UsageError(f"{path}: depth is {depth.shape[0]}x{depth.shape[1]} (H x W), "
                             f"not the aspect of its colour image {color_hw[0]}x{color_hw[1]}")
        return torch.from_numpy(resize_depth(depth, (w, h)))

    def _relative_pose(self, row: int, folder: Path, f0: int, f1: int) -> np.ndarray:
        if self.rel_pose is not None:
            T = np.eye(4)
            T[:3] = self.rel_pose[row].reshape(3, 4)
            return T
        T0 = read_scannet_pose(folder / "pose" / f"{f0}.txt")
        T1 = read_scannet_pose(folder / "pose" / f"{f1}.txt")
        return relative_pose_c2w(T0, T1)

    def __getitem__(self, index: int) -> dict[str, Any]:
        index = int(index)
        if not 0 <= index < len(self):
            raise IndexError(f"index {index} out of range for {len(self)} pairs")
        row = int(self._rows[index])
        scene, sub, f0, f1 = (int(v) for v in self.names[row])
        folder = self.scene_dir(scene, sub)
        image0, scale0 = self._image(folder, f0)
        image1, scale1 = self._image(folder, f1)
        K = scale_intrinsics(self.intrinsics[scene_key(scene, sub)], self._k_scale)
        T = self._relative_pose(row, folder, f0, f1)
        f32 = torch.float32
        item: dict[str, Any] = {
            "image0": image0,
            "image1": image1,
            "K0": torch.as_tensor(K, dtype=f32),
            "K1": torch.as_tensor(K, dtype=f32),
            "T_0to1": torch.as_tensor(T, dtype=f32),
            "T_1to0": torch.as_tensor(np.linalg.inv(T), dtype=f32),
            "scale0": torch.from_numpy(scale0),
            "scale1": torch.from_numpy(scale1),
            "image_size": torch.tensor(self.image_size, dtype=torch.int64),
            "pair_id": f"{scene_key(scene, sub)}_{f0}_{f1}",
        }
        if self.load_depth:
            item["depth0"] = self._depth(folder, f0, scale0)
            item["depth1"] = self._depth(folder, f1, scale1)
        return item

    @classmethod
    def from_list(
        cls, root: str | Path | None, index_dir: str | Path, list_file: str | Path,
        intrinsics: str | Path, **kwargs: Any,
    ) -> ScanNetDataset:
        """Training scenes from a list file (LoFTR's ``scene_data/train_list/*.txt``).

        Args:
            root: dataset root (``data/scannet/train``).
            index_dir: folder with one ``<name>.npz`` per listed scene
                (``data/scannet/index/scene_data/train``).
            list_file: one index name per line (the ``.npz`` suffix optional).
            intrinsics: the ``intrinsics.npz`` file.
            **kwargs: forwarded to the constructor; ``mode`` defaults to ``"train"``.
        """
        listed = check_file(Path(list_file), "ScanNet scene list")
        names = [ln.split()[0] for ln in listed.read_text().splitlines() if ln.strip()]
        paths = [Path(index_dir) / (n if n.endswith(".npz") else f"{n}.npz") for n in names]
        kwargs.setdefault("mode", "train")
        return cls(root, paths, intrinsics, **kwargs)

    def __repr__(self) -> str:
        return (f"{type(self).__name__}(root={str(self.root)!r}, mode={self.mode!r}, "
                f"pairs={len(self)}, image_size={self.image_size})")


class ScanNet1500(ScanNetDataset):
    """The ScanNet-1500 test benchmark (LoFTR / SuperGlue): 1500 pairs at 640x480.

    Args:
        root: the ScanNet-1500 root, holding ``scannet_test_1500/`` (data/README.md).
        index: folder with ``test.npz`` and ``intrinsics.npz``; None looks in ``root``.
        image_size: (H, W), 480x640 in the protocol.
        name: benchmark name.

    Raises:
        FileNotFoundError: root or index files missing (points to data/README.md).
    """

    def __init__(
        self,
        root: str | Path | None,
        index: str | Path | None = None,
        *,
        image_size: Sequence[int] = INTRINSICS_SIZE,
        name: str = "scannet1500",
    ) -> None:
        root_dir, index_dir = resolve_benchmark_dirs(root, index, name)
        super().__init__(root_dir, index_dir / "test.npz", index_dir / "intrinsics.npz",
                         mode="test", image_dir="scannet_test_1500", image_size=image_size,
                         load_depth=False, name=name)
