"""Any folder of calibrated image pairs: ``DIR/pairs.npz`` (or ``.json`` / ``.csv``) and
``DIR/images/``; :mod:`twoview.data.pairs_file` describes the pairs file and its checks.

Selection, in this order: ``scenes``, the GT rotation range, then a seeded subsample of
``max_pairs`` (:func:`~twoview.data.pairs_file.subsample`). The selected pairs' images must
exist when the dataset is built; no pair is skipped silently.

Images are read as grayscale at their stored size and never resized, so K stays valid as
given. A matcher with its own ``image_size`` (LightGlue) detects at that size and scales
the keypoints back to the images it was given, so the matches and K share one frame.

Example:
    >>> ds = CalibratedPairs("DIR", scenes=["fountain"], max_rot_deg=45, max_pairs=100)
    >>> MatchedPairs(ds, SIFTMatcher(), cache_dir="~/.cache/twoview/matches")
"""

from __future__ import annotations

import hashlib
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import cv2
import numpy as np
import torch
from torch.utils.data import Dataset

from twoview.data.pairs_file import find_pairs_file, read_pairs_file, rotation_deg, subsample
from twoview.errors import UsageError

__all__ = ["CalibratedPairs"]


class CalibratedPairs(Dataset):
    """Calibrated image pairs of a folder: ``root/<pairs file>`` and ``root/<image_dir>/``.

    Args:
        root: the folder (``~`` expanded).
        pairs_file: the pairs file, relative to ``root`` or absolute; None: the single one
            of ``pairs.npz``, ``pairs.json``, ``pairs.csv`` in ``root``.
        image_dir: folder under ``root`` the ``im0`` / ``im1`` paths are relative to.
        scenes: keep only the pairs of these scenes (needs ``scene``; an unknown name is an
            error); None: all.
        min_rot_deg, max_rot_deg: keep the pairs whose GT rotation angle (``rot_deg``, else
            computed from ``T_0to1``) lies in [min, max]; None: no bound.
        max_pairs: after the filters, a seeded random subsample of this many pairs, kept in
            file order (:func:`~twoview.data.pairs_file.subsample`: the same file and seed
            give the same pairs); None: all.
        seed: seed of the subsample.
        name: benchmark name reported by :func:`twoview.evaluation.evaluate`.

    Raises:
        FileNotFoundError: no folder, no pairs file, or a selected pair's image is missing.
        ValueError: a bad pairs file (:func:`~twoview.data.pairs_file.read_pairs_file`),
            bad filters, or no pair left after them.

    Each item (H_i, W_i: the stored size of image i): ``image0``, ``image1``: (1, H_i, W_i)
    float32 grayscale in [0, 1]; ``K0``, ``K1``: (3, 3) float32 as in the file;
    ``T_0to1``, ``T_1to0``: (4, 4) float32; ``scale0``, ``scale1``: (2,) float32 ones (no
    resize); ``image_size0``, ``image_size1``: (2,) int64 ``(H_i, W_i)``; ``scene``: str
    (``""`` without scenes); ``rot_deg``: float; ``pair_id``: str ``"<im0>|<im1>#<digest>"``,
    where the digest hashes both image files' bytes. :class:`~twoview.data.MatchedPairs`
    keys its on-disk cache by the matcher configuration and ``pair_id``, so the digest
    keeps apart folders with the same file names and rematches a pair whose image changed.
    """

    image_size = None
    """Images keep their stored size (read by :attr:`MatchedPairs.cache_key`)."""

    def __init__(
        self,
        root: str | Path | None,
        pairs_file: str | Path | None = None,
        *,
        image_dir: str = "images",
        scenes: Sequence[str] | str | None = None,
        min_rot_deg: float | None = None,
        max_rot_deg: float | None = None,
        max_pairs: int | None = None,
        seed: int = 0,
        name: str = "pairs",
    ) -> None:
        super().__init__()
        if root is None or str(root).strip() in ("", "None", "null"):
            raise FileNotFoundError(f"{name}: no folder given; set data.root=DIR (DIR holds "
                                    "pairs.npz and images/)")
        self.root = Path(root).expanduser()
        if not self.root.is_dir():
            raise FileNotFoundError(f"{name}: folder not found: {self.root}")
        self.name = name
        self.pairs_path = find_pairs_file(self.root, pairs_file)
        self.image_root = self.root / str(image_dir or "")
        data = read_pairs_file(self.pairs_path)
        self.im0, self.im1 = data["im0"], data["im1"]
        self.K0, self.K1, self.T_0to1 = data["K0"], data["K1"], data["T_0to1"]
        n = len(self.im0)
        self.scene = data.get("scene", np.full(n, "", dtype=np.str_))
        self.rot_deg = data["rot_deg"] if "rot_deg" in data else rotation_deg(self.T_0to1)
        keep = np.ones(n, dtype=bool)
        if scenes is not None:
            wanted = [scenes] if isinstance(scenes, str) else [str(s) for s in scenes]
            if "scene" not in data:
                raise UsageError(f"{self.pairs_path}: scenes={wanted} given, but the file "
                                 "has no 'scene' key")
            unknown = sorted(set(wanted) - set(self.scene.tolist()))
            if unknown:
                raise UsageError(f"{self.pairs_path}: unknown scene(s) {unknown}; the file "
                                 f"has {sorted(set(self.scene.tolist()))}")
            keep &= np.isin(self.scene, wanted)
        lo = -np.inf if min_rot_deg is None else float(min_rot_deg)
        hi = np.inf if max_rot_deg is None else float(max_rot_deg)
        if lo > hi:
            raise UsageError(f"min_rot_deg ({lo:g}) > max_rot_deg ({hi:g})")
        keep &= (self.rot_deg >= lo) & (self.rot_deg <= hi)
        rows = np.flatnonzero(keep)
        if rows.size == 0:
            raise UsageError(f"{self.pairs_path}: no pair left of {n} after the filters "
                             f"(scenes={scenes}, rotation in [{lo:g}, {hi:g}] deg)")
        self.rows = rows[subsample(rows.size, max_pairs, seed)]
        for i in self.rows:
            for key in ("im0", "im1"):
                path = self.image_root / data[key][i]
                if not path.is_file():
                    raise FileNotFoundError(f"{self.pairs_path}: pair {i}: image not found: "
                                            f"{path}")

    def __len__(self) -> int:
        return int(self.rows.size)

    def _image(self, row: int, view: int) -> tuple[torch.Tensor, bytes]:
        rel = (self.im0, self.im1)[view][row]
        path = self.image_root / rel
        raw = path.read_bytes()
        gray = cv2.imdecode(np.frombuffer(raw, dtype=np.uint8), cv2.IMREAD_GRAYSCALE)
        if gray is None:
            raise UsageError(f"{path}: not an image OpenCV can read")
        K = (self.K0, self.K1)[view][row]
        h, w = gray.shape
        if not (0 <= K[0, 2] <= w and 0 <= K[1, 2] <= h):
            raise UsageError(f"{self.pairs_path}: pair {row}: the principal point "
                             f"({K[0, 2]:g}, {K[1, 2]:g}) of K{view} lies outside its {w}x{h} "
                             f"image {rel}; K must be valid at the stored resolution")
        image = torch.from_numpy(gray.astype(np.float32) / 255.0)[None]
        return image, raw

    def __getitem__(self, index: int) -> dict[str, Any]:
        index = int(index)
        if not 0 <= index < len(self):
            raise IndexError(f"index {index} out of range for {len(self)} pairs")
        row = int(self.rows[index])
        image0, raw0 = self._image(row, 0)
        image1, raw1 = self._image(row, 1)
        digest = hashlib.blake2b(raw0, digest_size=6)
        digest.update(raw1)
        T = self.T_0to1[row]
        f32 = torch.float32
        return {
            "image0": image0,
            "image1": image1,
            "K0": torch.as_tensor(self.K0[row], dtype=f32),
            "K1": torch.as_tensor(self.K1[row], dtype=f32),
            "T_0to1": torch.as_tensor(T, dtype=f32),
            "T_1to0": torch.as_tensor(np.linalg.inv(T), dtype=f32),
            "scale0": torch.ones(2, dtype=f32),
            "scale1": torch.ones(2, dtype=f32),
            "image_size0": torch.tensor(image0.shape[-2:], dtype=torch.int64),
            "image_size1": torch.tensor(image1.shape[-2:], dtype=torch.int64),
            "scene": str(self.scene[row]),
            "rot_deg": float(self.rot_deg[row]),
            "pair_id": f"{self.im0[row]}|{self.im1[row]}#{digest.hexdigest()}",
        }

    def __repr__(self) -> str:
        return (f"CalibratedPairs(root={str(self.root)!r}, "
                f"pairs_file={self.pairs_path.name!r}, pairs={len(self)})")
