"""MegaDepth image pairs in LoFTR's layout: MegaDepth-1500 and the training / validation scenes.

A scene-info ``.npz`` is a pickled dict (``np.load(path, allow_pickle=True)``; layout in
data/README.md) with ``image_paths``, ``depth_paths`` (relative to the dataset
root), ``intrinsics`` (3x3 at the original resolution), ``poses`` (4x4 world-to-camera) and
``pair_infos``, a list of ``((i, j), overlap, central_matches)``; entries of unused images
are None. A list file names the scene infos to use, one per line, without ``.npz``.

Preprocessing (LoFTR's MegaDepth-1500 protocol): grayscale; the longer side resized to
``image_size`` (840) with ``cv2.resize``; each side floored to a multiple of ``divisible_by``
(8); zero-padded at the bottom right to a ``image_size`` square, with a validity mask. Unlike
LoFTR, K is rescaled to the resized image (so keypoints and K share one frame), and a loaded
depth is resized (nearest) and padded like its image. ``T_0to1 = T1 @ inv(T0)``.

Example:
    >>> ds = MegaDepth1500("data/megadepth/test", "data/index/megadepth_test_1500_scene_info")
    >>> ds[0]["image0"].shape, ds[0]["mask0"].shape
    (torch.Size([1, 840, 840]), torch.Size([840, 840]))
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import Any

import h5py
import numpy as np
import torch
from torch.utils.data import Dataset

from twoview.data.images import (
    check_file,
    divisible_wh,
    image_to_tensor,
    missing_data_error,
    pad_bottom_right,
    read_gray,
    resize_depth,
    resize_gray,
    resized_wh,
    resolve_benchmark_dirs,
    resolve_root,
    scale_intrinsics,
)
from twoview.errors import UsageError

__all__ = [
    "SCENE_INFO_KEYS",
    "MegaDepth1500",
    "MegaDepthDataset",
    "load_scene_info",
    "read_megadepth_depth",
    "read_scene_list",
]

SCENE_INFO_KEYS = ("image_paths", "depth_paths", "intrinsics", "poses", "pair_infos")


def load_scene_info(path: str | Path) -> dict[str, Any]:
    """Load one scene-info file (a pickled dict saved with ``.npz`` suffix).

    Raises:
        FileNotFoundError: when the file is absent (points to data/README.md).
        ValueError: when it is not a dict with :data:`SCENE_INFO_KEYS`.
    """
    path = check_file(Path(path), "MegaDepth scene info")
    data = np.load(path, allow_pickle=True)
    if isinstance(data, np.lib.npyio.NpzFile):  # tolerate a real npz archive
        with data:
            data = {k: data[k] for k in data.files}
    elif isinstance(data, np.ndarray) and data.dtype == object and data.ndim == 0:
        data = data.item()
    if not isinstance(data, dict) or any(k not in data for k in SCENE_INFO_KEYS):
        keys = sorted(data) if isinstance(data, dict) else type(data).__name__
        raise UsageError(f"{path}: expected a dict with keys {SCENE_INFO_KEYS}, got {keys}")
    return data


def read_scene_list(path: str | Path) -> list[str]:
    """Scene-info names of a list file, one per line (a ``.npz`` suffix is stripped)."""
    path = check_file(Path(path), "MegaDepth scene list")
    names = [ln.split()[0] for ln in path.read_text().splitlines() if ln.strip()]
    return [n.removesuffix(".npz") for n in names]


def read_megadepth_depth(path: str | Path) -> np.ndarray:
    """A MegaDepth ``.h5`` depth map (dataset ``depth``) as (H, W) float32; 0 = unknown.

    Raises:
        FileNotFoundError: when the file is absent.
    """
    path = check_file(Path(path), "MegaDepth depth")
    with h5py.File(path, "r") as f:
        return np.asarray(f["depth"], dtype=np.float32)


class MegaDepthDataset(Dataset):
    """MegaDepth image pairs from LoFTR scene-info files.

    Args:
        root: dataset root that the scene-info paths are relative to.
        scene_infos: scene-info ``.npz`` paths; their order (then ``pair_infos`` order) fixes
            the pair order.
        image_size: target length of the longer side (840 for MegaDepth-1500; None keeps
            the original size).
        divisible_by: floor each resized side to a multiple of this (8).
        pad: zero-pad bottom-right to an ``image_size`` square (needs ``image_size``).
        load_depth: also load the ``.h5`` depths, which training needs (on by default;
            :class:`MegaDepth1500` evaluates without them).
        min_overlap_score: keep pairs with overlap >= this (LoFTR trains with 0.0 and the
            ``scene_info_0.1_0.7`` bins).
        max_overlap_score: keep pairs with overlap <= this.
        name: benchmark name reported by :func:`twoview.evaluation.evaluate`.

    Raises:
        FileNotFoundError: missing root or scene info (the message points to data/README.md).
        ValueError: malformed scene info, or ``pad`` without ``image_size``.

    Each item (S = ``image_size`` when padded, else the resized size per image):
        ``image0``, ``image1``: (1, S, S) float32 grayscale in [0, 1], zero in the padding;
        ``mask0``, ``mask1``: (S, S) bool valid pixels (only when ``pad``); ``K0``, ``K1``:
        (3, 3) float32 at the resized resolution; ``T_0to1``, ``T_1to0``: (4, 4) float32;
        ``scale0``, ``scale1``: (2,) float32 ``[w_orig / w_new, h_orig / h_new]``;
        ``image_size``: (2,) int64 (H, W) of the image tensors; ``overlap``: float;
        ``pair_id``: str ``"<scene_info>/<stem0>-<stem1>"``; with depth, ``depth0``,
        ``depth1``: (S, S) float32, resized (nearest) and padded like the images.
    """

    def __init__(
        self,
        root: str | Path | None,
        scene_infos: Sequence[str | Path],
        *,
        image_size: int | None = 840,
        divisible_by: int = 8,
        pad: bool = True,
        load_depth: bool = True,
        min_overlap_score: float = 0.0,
        max_overlap_score: float = 1.0,
        name: str = "megadepth",
    ) -> None:
        super().__init__()
        self.root = resolve_root(root, f"{name} dataset root")
        if pad and not image_size:
            raise UsageError("pad=True needs image_size (the square side)")
        self.name = name
        self.image_size = None if not image_size else int(image_size)
        self.divisible_by = int(divisible_by)
        self.pad = bool(pad)
        self.load_depth = bool(load_depth)
        if isinstance(scene_infos, str | Path):
            scene_infos = [scene_infos]
        self.scenes: list[tuple[str, dict[str, Any]]] = []
        self.pairs: list[tuple[int, int, int, float]] = []
        for path in scene_infos:
            info = load_scene_info(path)
            s = len(self.scenes)
            self.scenes.append((Path(path).name.removesuffix(".npz"), info))
            for (ij, overlap, *_rest) in info["pair_infos"]:
                i, j = (int(v) for v in np.asarray(ij).ravel()[:2])
                if min_overlap_score <= float(overlap) <= max_overlap_score:
                    self.pairs.append((s, i, j, float(overlap)))

    def __len__(self) -> int:
        return len(self.pairs)

    def _view(self, info: dict[str, Any], i: int) -> dict[str, Any]:
        image = read_gray(self.root / str(info["image_paths"][i]))
        h0, w0 = image.shape
        w, h = divisible_wh(*resized_wh(w0, h0, self.image_size), self.divisible_by)
        scale = np.array([w0 / w, h0 / h], dtype=np.float32)
        image = resize_gray(image, (w, h))
        out: dict[str, Any] = {"scale": torch.from_numpy(scale)}
        K = scale_intrinsics(np.asarray(info["intrinsics"][i], dtype=np.float64), scale)
        out["K"] = torch.as_tensor(K, dtype=torch.float32)
        depth = None
        if self.load_depth:
            depth_path = self.root / str(info["depth_paths"][i])
            depth = read_megadepth_depth(depth_path)
            if depth.shape != (h0, w0):
                raise UsageError(f"{depth_path}: depth is {depth.shape[0]}x{depth.shape[1]}, "
                                 f"its image is {h0}x{w0} (H x W); they must match")
            depth = resize_depth(depth, (w, h))
        if self.pad:
            side = self.image_size
            image, mask = pad_bottom_right(image, (side, side))
            out["mask"] = torch.from_numpy(mask)
            if depth is not None:
                depth, _ = pad_bottom_right(depth, (side, side))
        out["image"] = image_to_tensor(image)
        if depth is not None:
            out["depth"] = torch.from_numpy(np.ascontiguousarray(depth))
        return out

    def __getitem__(self, index: int) -> dict[str, Any]:
        index = int(index)
        if not 0 <= index < len(self):
            raise IndexError(f"index {index} out of range for {len(self)} pairs")
        s, i, j, overlap = self.pairs[index]
        scene, info = self.scenes[s]
        poses = info["poses"]
        if poses[i] is None or poses[j] is None:
            raise UsageError(f"{scene}: pair ({i}, {j}) has no pose")
        T0 = np.asarray(poses[i], dtype=np.float64)
        T1 = np.asarray(poses[j], dtype=np.float64)
        T = T1 @ np.linalg.inv(T0)
        v0, v1 = self._view(info, i), self._view(info, j)
        f32 = torch.float32
        item: dict[str, Any] = {"image0": v0["image"], "image1": v1["image"]}
        if self.pad:
            item["mask0"], item["mask1"] = v0["mask"], v1["mask"]
        item.update({
            "K0": v0["K"],
            "K1": v1["K"],
            "T_0to1": torch.as_tensor(T, dtype=f32),
            "T_1to0": torch.as_tensor(np.linalg.inv(T), dtype=f32),
            "scale0": v0["scale"],
            "scale1": v1["scale"],
            "image_size": torch.tensor(v0["image"].shape[-2:], dtype=torch.int64),
            "overlap": overlap,
            "pair_id": f"{scene}/{self._stem(info, i)}-{self._stem(info, j)}",
        })
        if self.load_depth:
            item["depth0"], item["depth1"] = v0["depth"], v1["depth"]
        return item

    @staticmethod
    def _stem(info: dict[str, Any], i: int) -> str:
        return Path(str(info["image_paths"][i])).stem

    @classmethod
    def from_list(
        cls, root: str | Path | None, index_dir: str | Path, list_file: str | Path,
        **kwargs: Any,
    ) -> MegaDepthDataset:
        """The scenes named in a list file (``trainvaltest_list/train_list.txt``, ...).

        Args:
            root: dataset root (``data/megadepth/train``).
            index_dir: folder of the scene-info files (``data/megadepth/index/scene_info_0.1_0.7``).
            list_file: scene-info names, one per line; a relative path is taken in
                ``index_dir`` first, then as given.
            **kwargs: forwarded to the constructor.
        """
        index_dir = Path(index_dir).expanduser()
        listed = Path(list_file).expanduser()
        if not listed.is_absolute() and (index_dir / listed).is_file():
            listed = index_dir / listed
        names = read_scene_list(listed)
        if not names:
            raise UsageError(f"{listed}: no scene-info names listed")
        return cls(root, [index_dir / f"{n}.npz" for n in names], **kwargs)

    def __repr__(self) -> str:
        return (f"{type(self).__name__}(root={str(self.root)!r}, scenes={len(self.scenes)}, "
                f"pairs={len(self)}, image_size={self.image_size}, pad={self.pad})")


class MegaDepth1500(MegaDepthDataset):
    """The MegaDepth-1500 test benchmark (LoFTR): 5 scene infos, 1500 pairs at 840 px.

    Args:
        root: the MegaDepth test root, holding ``Undistorted_SfM/`` (data/README.md).
        index: folder with ``megadepth_test_1500.txt`` and the 5 scene infos; None looks in
            ``root``.
        list_file: the list file name inside ``index``.
        image_size: longer side (840), also the padded square side.
        divisible_by: side multiple (8).
        name: benchmark name.

    Raises:
        FileNotFoundError: root or index files missing (points to data/README.md).
    """

    def __init__(
        self,
        root: str | Path | None,
        index: str | Path | None = None,
        *,
        list_file: str = "megadepth_test_1500.txt",
        image_size: int = 840,
        divisible_by: int = 8,
        name: str = "megadepth1500",
    ) -> None:
        root_dir, index_dir = resolve_benchmark_dirs(root, index, name)
        listed = index_dir / list_file
        if not listed.is_file():
            raise missing_data_error(listed, "MegaDepth-1500 list file")
        infos = [index_dir / f"{n}.npz" for n in read_scene_list(listed)]
        super().__init__(root_dir, infos, image_size=image_size, divisible_by=divisible_by,
                         pad=True, load_depth=False, name=name)
