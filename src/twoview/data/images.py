"""Image, depth and path helpers shared by the image-pair datasets (ScanNet, MegaDepth).

Conventions: images are grayscale; sizes are ``(H, W)`` unless a name says ``wh``; a
``scale`` is LoFTR's ``[w_orig / w_new, h_orig / h_new]``, so original pixel coordinates are
``x_new * scale``; resized intrinsics are ``diag(1 / sx, 1 / sy, 1) @ K``. Resizing uses
``cv2.resize`` with its default bilinear interpolation, as LoFTR's loaders do; depths are
resized with nearest-neighbour interpolation so no depth is blended across edges.

Every missing file or folder raises one :class:`FileNotFoundError` that names the path and
points to ``data/README.md`` (see :func:`missing_data_error`).
"""

from __future__ import annotations

import math
from pathlib import Path

import cv2
import numpy as np
import torch

__all__ = [
    "DATA_README",
    "check_dir",
    "check_file",
    "divisible_wh",
    "image_to_tensor",
    "missing_data_error",
    "pad_bottom_right",
    "read_gray",
    "read_image",
    "resize_depth",
    "resize_gray",
    "resized_wh",
    "resolve_benchmark_dirs",
    "resolve_root",
    "scale_intrinsics",
]

DATA_README = "data/README.md"
"""Where the expected dataset layout is documented (relative to the repository root)."""


def missing_data_error(path: str | Path | None, what: str) -> FileNotFoundError:
    """The one error every loader raises for absent data.

    Args:
        path: the missing file or folder (None when no root was configured at all).
        what: what was being looked for, e.g. ``"ScanNet-1500 index test.npz"``.

    Returns:
        A FileNotFoundError naming ``path`` and pointing to ``data/README.md``.
    """
    if path is None:
        msg = (f"{what}: no dataset root is set; pass root=... (on the command line: "
               f"data.root=PATH). See {DATA_README} for the expected layout.")
        return FileNotFoundError(msg)
    msg = f"{what} not found: {path}. See {DATA_README} for the expected layout."
    return FileNotFoundError(msg)


def resolve_root(root: str | Path | None, what: str) -> Path:
    """``root`` as an existing directory (``~`` expanded, not resolved through symlinks).

    Raises:
        FileNotFoundError: when ``root`` is None or not a directory.
    """
    if root is None or str(root).strip() in ("", "None", "null"):
        raise missing_data_error(None, what)
    return check_dir(Path(root).expanduser(), what)


def check_dir(path: Path, what: str) -> Path:
    """``path`` if it is a directory, else the clear :func:`missing_data_error`."""
    if not path.is_dir():
        raise missing_data_error(path, what)
    return path


def check_file(path: Path, what: str) -> Path:
    """``path`` if it is a file, else the clear :func:`missing_data_error`."""
    if not path.is_file():
        raise missing_data_error(path, what)
    return path


def read_image(path: str | Path, flags: int, what: str) -> np.ndarray:
    """Read an image file with ``cv2.imread(path, flags)``.

    Args:
        path: image file (any format OpenCV reads).
        flags: OpenCV imread flags, e.g. ``cv2.IMREAD_GRAYSCALE``.
        what: what the file is, for the error message.

    Returns:
        The array OpenCV returns, e.g. (H, W) uint8 for grayscale.

    Raises:
        FileNotFoundError: when the file is absent or unreadable.
    """
    path = Path(path)
    image = cv2.imread(str(path), flags) if path.is_file() else None
    if image is None:
        raise missing_data_error(path, what)
    return image


def read_gray(path: str | Path) -> np.ndarray:
    """Read an image file as (H, W) uint8 grayscale; see :func:`read_image`."""
    return read_image(path, cv2.IMREAD_GRAYSCALE, "image")


def resolve_benchmark_dirs(
    root: str | Path | None, index: str | Path | None, name: str
) -> tuple[Path, Path]:
    """The (root, index) folders of a test benchmark; the index defaults to the root.

    Raises:
        FileNotFoundError: when ``root`` is None or not a directory.
    """
    root_dir = resolve_root(root, f"{name} dataset root")
    return root_dir, root_dir if index is None else Path(index).expanduser()


def resize_gray(image: np.ndarray, size_wh: tuple[int, int]) -> np.ndarray:
    """Bilinear resize (``cv2.resize`` default) to ``(W, H)``; a no-op at the same size."""
    w, h = int(size_wh[0]), int(size_wh[1])
    if image.shape[:2] == (h, w):
        return image
    return cv2.resize(image, (w, h))


def resize_depth(depth: np.ndarray, size_wh: tuple[int, int]) -> np.ndarray:
    """Nearest-neighbour resize of a (H, W) depth map to ``(W, H)``."""
    w, h = int(size_wh[0]), int(size_wh[1])
    if depth.shape[:2] == (h, w):
        return depth
    return cv2.resize(depth, (w, h), interpolation=cv2.INTER_NEAREST)


def resized_wh(w: int, h: int, longer: int | None) -> tuple[int, int]:
    """Size with the longer side resized to ``longer`` (rounded), LoFTR's ``get_resized_wh``.

    Args:
        w, h: original width and height.
        longer: target length of the longer side; None or <= 0 keeps the size.

    Returns:
        ``(w_new, h_new)``.
    """
    if longer is None or longer <= 0:
        return int(w), int(h)
    s = float(longer) / max(h, w)
    return int(round(w * s)), int(round(h * s))


def divisible_wh(w: int, h: int, df: int | None) -> tuple[int, int]:
    """Each side floored to a multiple of ``df`` (None or <= 1: unchanged)."""
    if df is None or df <= 1:
        return int(w), int(h)
    return int(w // df * df), int(h // df * df)


def pad_bottom_right(
    array: np.ndarray, size_hw: tuple[int, int]
) -> tuple[np.ndarray, np.ndarray]:
    """Zero-pad a 2-D array at the bottom and right to ``size_hw``.

    Args:
        array: (H, W) image or depth.
        size_hw: target ``(H_pad, W_pad)``, each >= the input size.

    Returns:
        padded: (H_pad, W_pad) array of the input dtype, zeros outside the input.
        mask: (H_pad, W_pad) bool, True on the input's pixels.

    Raises:
        ValueError: when the target is smaller than the input.
    """
    h, w = array.shape[:2]
    hp, wp = int(size_hw[0]), int(size_hw[1])
    if hp < h or wp < w:
        raise ValueError(f"pad_bottom_right: target {(hp, wp)} smaller than input {(h, w)}")
    padded = np.zeros((hp, wp), dtype=array.dtype)
    padded[:h, :w] = array
    mask = np.zeros((hp, wp), dtype=bool)
    mask[:h, :w] = True
    return padded, mask


def image_to_tensor(image: np.ndarray) -> torch.Tensor:
    """(H, W) uint8 image -> (1, H, W) float32 tensor in [0, 1]."""
    return torch.from_numpy(np.ascontiguousarray(image, dtype=np.float32) / 255.0)[None]


def scale_intrinsics(K: np.ndarray, scale: np.ndarray | tuple[float, float]) -> np.ndarray:
    """Intrinsics of an image resized by ``1 / scale``: ``diag(1 / sx, 1 / sy, 1) @ K``.

    Args:
        K: (3, 3) intrinsics of the original image.
        scale: ``(sx, sy) = (w_orig / w_new, h_orig / h_new)``.

    Returns:
        (3, 3) float64 intrinsics of the resized image.
    """
    sx, sy = float(scale[0]), float(scale[1])
    if not (math.isfinite(sx) and math.isfinite(sy) and sx > 0 and sy > 0):
        raise ValueError(f"scale must be positive and finite, got {(sx, sy)}")
    return np.diag([1.0 / sx, 1.0 / sy, 1.0]) @ np.asarray(K, dtype=np.float64).reshape(3, 3)
