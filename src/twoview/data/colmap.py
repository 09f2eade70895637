"""COLMAP sparse models (text or binary) -> calibrated pairs for :class:`CalibratedPairs`.

:func:`read_model` reads ``cameras``, ``images`` and ``points3D`` of a sparse model folder,
``.bin`` or ``.txt`` (both present: the binary files, as COLMAP itself prefers), following
COLMAP's documented output format (little-endian binary). The parser is written here
rather than taken from ``pycolmap``: pycolmap's wheel is a large compiled package, and the
three files are simple enough to read with ``struct`` and NumPy.

Conventions converted on the way:

* COLMAP puts the centre of the top-left pixel at (0.5, 0.5); twoview (OpenCV, the
  matchers) at (0, 0). So ``cx = cx_colmap - 0.5`` and ``cy = cy_colmap - 0.5``.
* An image's ``(qvec, tvec)`` is its world-to-camera pose (Hamilton quaternion
  ``qw, qx, qy, qz``), so ``T_0to1 = T_w2c(1) @ inv(T_w2c(0))``.

Only pinhole cameras are accepted: PINHOLE, SIMPLE_PINHOLE, and SIMPLE_RADIAL, RADIAL,
OPENCV, FULL_OPENCV whose distortion parameters are all exactly 0. Any other camera used
by a registered image is refused with a one-line ``ValueError`` naming it (undistort the
model first: ``colmap image_undistorter`` writes PINHOLE cameras).

Example:
    >>> model = read_model("sparse/0")
    >>> pairs = select_pairs(model, min_covisible=100, max_rot_deg=45)
    >>> write_pairs_npz("DIR/pairs.npz", pairs)
"""

from __future__ import annotations

import struct
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from scipy import sparse

from twoview.data.pairs_file import rotation_deg, subsample
from twoview.errors import UsageError

__all__ = ["CAMERA_MODELS", "Camera", "ColmapModel", "Image", "camera_matrix", "covisibility",
           "qvec_to_rotmat", "read_model", "select_pairs", "world_to_camera"]

CAMERA_MODELS: dict[int, tuple[str, int]] = {
    0: ("SIMPLE_PINHOLE", 3), 1: ("PINHOLE", 4), 2: ("SIMPLE_RADIAL", 4), 3: ("RADIAL", 5),
    4: ("OPENCV", 8), 5: ("OPENCV_FISHEYE", 8), 6: ("FULL_OPENCV", 12), 7: ("FOV", 5),
    8: ("SIMPLE_RADIAL_FISHEYE", 4), 9: ("RADIAL_FISHEYE", 5), 10: ("THIN_PRISM_FISHEYE", 12),
    11: ("RAD_TAN_THIN_PRISM_FISHEYE", 16),
}
"""COLMAP's camera model ids: (name, number of parameters)."""

_NUM_PARAMS = dict(CAMERA_MODELS.values())
# pinhole models: the layout of their focal lengths / principal point, then distortion
_SINGLE_FOCAL = {"SIMPLE_PINHOLE", "SIMPLE_RADIAL", "RADIAL"}
_PINHOLE_LIKE = _SINGLE_FOCAL | {"PINHOLE", "OPENCV", "FULL_OPENCV"}


@dataclass(frozen=True)
class Camera:
    """A COLMAP camera: ``params`` (P,) float64 in the model's order."""

    id: int
    model: str
    width: int
    height: int
    params: np.ndarray


@dataclass(frozen=True)
class Image:
    """A registered image: world-to-camera ``qvec`` (4,) ``qw, qx, qy, qz`` and ``tvec``
    (3,); ``name`` is relative to the image folder COLMAP ran on."""

    id: int
    qvec: np.ndarray
    tvec: np.ndarray
    camera_id: int
    name: str


@dataclass(frozen=True)
class ColmapModel:
    """A sparse model: cameras and images by id; ``tracks`` maps each 3D point id to the
    (L,) int64 ids of the images that observe it."""

    path: Path
    cameras: dict[int, Camera]
    images: dict[int, Image]
    tracks: dict[int, np.ndarray]


def qvec_to_rotmat(qvec: np.ndarray) -> np.ndarray:
    """(3, 3) rotation of a Hamilton quaternion ``qw, qx, qy, qz`` (normalised first)."""
    w, x, y, z = np.asarray(qvec, dtype=np.float64) / np.linalg.norm(qvec)
    return np.array([
        [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
        [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
        [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
    ])


def world_to_camera(image: Image) -> np.ndarray:
    """(4, 4) world-to-camera pose ``[R | t]`` of an image."""
    T = np.eye(4)
    T[:3, :3] = qvec_to_rotmat(image.qvec)
    T[:3, 3] = image.tvec
    return T


def camera_matrix(camera: Camera) -> np.ndarray:
    """(3, 3) K of a pinhole camera, pixel centres at integer coordinates (module docstring).

    Raises:
        ValueError: a non-pinhole model, or non-zero distortion (one line naming the camera).
    """
    p = np.asarray(camera.params, dtype=np.float64)
    if camera.model not in _PINHOLE_LIKE:
        raise UsageError(f"camera {camera.id}: model {camera.model} is not a pinhole model; "
                         "undistort the model first (colmap image_undistorter)")
    if camera.model in _SINGLE_FOCAL:
        (fx, cx, cy), fy, distortion = p[:3], p[0], p[3:]
    else:
        (fx, fy, cx, cy), distortion = p[:4], p[4:]
    if np.any(distortion != 0):
        raise UsageError(f"camera {camera.id}: model {camera.model} has non-zero distortion "
                         f"{distortion.tolist()}; undistort the model first "
                         "(colmap image_undistorter)")
    return np.array([[fx, 0.0, cx - 0.5], [0.0, fy, cy - 0.5], [0.0, 0.0, 1.0]])


def _model_file(folder: Path, stem: str) -> Path:
    for suffix in (".bin", ".txt"):
        if (folder / f"{stem}{suffix}").is_file():
            return folder / f"{stem}{suffix}"
    raise FileNotFoundError(f"{folder}: not a COLMAP sparse model (no {stem}.bin or "
                            f"{stem}.txt)")


def _text_lines(path: Path) -> list[str]:
    return [ln for ln in path.read_text().splitlines() if not ln.lstrip().startswith("#")]


def _cameras_text(path: Path) -> dict[int, Camera]:
    cameras = {}
    for ln in _text_lines(path):
        tok = ln.split()
        if not tok:
            continue
        if len(tok) < 4 or tok[1] not in _NUM_PARAMS:
            raise UsageError(f"{path}: bad camera line {ln[:60]!r}")
        if len(tok) - 4 != _NUM_PARAMS[tok[1]]:
            raise UsageError(f"{path}: camera {tok[0]} ({tok[1]}) has {len(tok) - 4} "
                             f"parameters, the model has {_NUM_PARAMS[tok[1]]}")
        cam = Camera(int(tok[0]), tok[1], int(tok[2]), int(tok[3]),
                     np.array(tok[4:], dtype=np.float64))
        cameras[cam.id] = cam
    return cameras


def _images_text(path: Path) -> dict[int, Image]:
    images = {}
    lines = _text_lines(path)
    i = 0
    while i < len(lines):
        tok = lines[i].split()
        if not tok:  # a blank line between records
            i += 1
            continue
        if len(tok) < 10:
            raise UsageError(f"{path}: bad image line {lines[i][:60]!r}")
        # NAME may contain spaces; the next line (possibly empty) holds the 2D points
        image = Image(int(tok[0]), np.array(tok[1:5], dtype=np.float64),
                      np.array(tok[5:8], dtype=np.float64), int(tok[8]),
                      lines[i].split(maxsplit=9)[9].strip())
        images[image.id] = image
        i += 2
    return images


def _points_text(path: Path) -> dict[int, np.ndarray]:
    tracks = {}
    for ln in _text_lines(path):
        tok = ln.split()
        if not tok:
            continue
        if len(tok) < 8 or (len(tok) - 8) % 2:
            raise UsageError(f"{path}: bad 3D point line {ln[:60]!r}")
        tracks[int(tok[0])] = np.array(tok[8::2], dtype=np.int64)
    return tracks


class _Reader:
    """Sequential little-endian reads from a binary model file."""

    def __init__(self, path: Path) -> None:
        self.path, self.data, self.pos = path, path.read_bytes(), 0

    def read(self, fmt: str) -> tuple[Any, ...]:
        values = struct.unpack_from("<" + fmt, self.data, self.pos)
        self.pos += struct.calcsize("<" + fmt)
        return values

    def array(self, dtype: np.dtype, count: int) -> np.ndarray:
        if self.pos + count * dtype.itemsize > len(self.data):
            raise struct.error("unexpected end of file")
        out = np.frombuffer(self.data, dtype=dtype, count=count, offset=self.pos)
        self.pos += out.nbytes
        return out

    def name(self) -> str:
        end = self.data.find(b"\0", self.pos)
        if end < 0:
            raise struct.error("unexpected end of file in an image name")
        out = self.data[self.pos:end].decode("utf-8")
        self.pos = end + 1
        return out


def _cameras_binary(r: _Reader) -> dict[int, Camera]:
    cameras = {}
    for _ in range(r.read("Q")[0]):
        cam_id, model_id, width, height = r.read("iiQQ")
        if model_id not in CAMERA_MODELS:
            raise UsageError(f"{r.path}: camera {cam_id} has unknown model id {model_id}")
        name, num = CAMERA_MODELS[model_id]
        cameras[cam_id] = Camera(cam_id, name, width, height, np.array(r.read("d" * num)))
    return cameras


def _images_binary(r: _Reader) -> dict[int, Image]:
    images = {}
    for _ in range(r.read("Q")[0]):
        image_id, *pose, camera_id = r.read("I7di")
        name = r.name()
        r.array(np.dtype([("xy", "<f8", 2), ("point3D_id", "<i8")]), r.read("Q")[0])
        images[image_id] = Image(image_id, np.array(pose[:4]), np.array(pose[4:]), camera_id,
                                 name)
    return images


def _points_binary(r: _Reader) -> dict[int, np.ndarray]:
    tracks = {}
    for _ in range(r.read("Q")[0]):
        point_id = r.read("Q3d3Bd")[0]
        track = r.array(np.dtype([("image_id", "<u4"), ("point2D_idx", "<u4")]),
                        r.read("Q")[0])
        tracks[point_id] = track["image_id"].astype(np.int64)
    return tracks


def read_model(path: str | Path) -> ColmapModel:
    """Read the COLMAP sparse model in folder ``path`` (module docstring).

    Raises:
        FileNotFoundError: a model file is missing.
        ValueError: a malformed file, or a 3D point seen by an image the model lacks.
    """
    folder = Path(path).expanduser()
    if not folder.is_dir():
        raise FileNotFoundError(f"COLMAP model folder not found: {folder}")
    files = {stem: _model_file(folder, stem) for stem in ("cameras", "images", "points3D")}
    readers = {"cameras": (_cameras_text, _cameras_binary),
               "images": (_images_text, _images_binary),
               "points3D": (_points_text, _points_binary)}
    parts: dict[str, Any] = {}
    for stem, file in files.items():
        text, binary = readers[stem]
        try:
            if file.suffix == ".txt":
                parts[stem] = text(file)
            else:
                r = _Reader(file)
                parts[stem] = binary(r)
                if r.pos != len(r.data):
                    raise UsageError(f"{file}: {len(r.data) - r.pos} bytes left after the "
                                     "last record")
        except (struct.error, UnicodeDecodeError) as err:
            raise UsageError(f"{file}: truncated or not a COLMAP {stem} file ({err})") from None
        except ValueError as err:
            if str(err).startswith(str(file)):
                raise
            raise UsageError(f"{file}: malformed COLMAP {stem} file ({err})") from None
    model = ColmapModel(folder, parts["cameras"], parts["images"], parts["points3D"])
    for image in model.images.values():
        if image.camera_id not in model.cameras:
            raise UsageError(f"{files['images']}: image {image.id} ({image.name}) uses camera "
                             f"{image.camera_id}, which {files['cameras'].name} lacks")
    if model.tracks:
        seen = np.concatenate(list(model.tracks.values()))
        unknown = ~np.isin(seen, np.fromiter(model.images, dtype=np.int64))
        if unknown.any():
            raise UsageError(f"{files['points3D']}: 3D points are seen by image(s) "
                             f"{sorted(set(seen[unknown].tolist()))[:5]}, which "
                             f"{files['images'].name} lacks")
    return model


def covisibility(model: ColmapModel, ids: list[int]) -> sparse.coo_matrix:
    """(I, I) sparse counts of the 3D points two images share, images in the order of
    ``ids``; the diagonal holds each image's own point count."""
    n = len(ids)
    if not model.tracks or n == 0:
        return sparse.coo_matrix((n, n), dtype=np.int64)
    seen = list(model.tracks.values())
    image_ids = np.concatenate(seen)
    points = np.repeat(np.arange(len(seen)), [t.size for t in seen])
    id_arr = np.asarray(ids, dtype=np.int64)
    order = np.argsort(id_arr)
    cols = order[np.searchsorted(id_arr[order], image_ids)]
    A = sparse.csr_matrix((np.ones(points.size, dtype=np.int64), (points, cols)),
                          shape=(len(seen), n))
    A.sum_duplicates()
    A.data[:] = 1  # a point seen twice in one image counts once
    return (A.T @ A).tocoo()


def _inverse_rigid(T: np.ndarray) -> np.ndarray:
    """Inverse of (..., 4, 4) rigid transforms: ``[R^T | -R^T t]``."""
    out = np.zeros_like(T)
    Rt = np.swapaxes(T[..., :3, :3], -1, -2)
    out[..., :3, :3] = Rt
    out[..., :3, 3] = -(Rt @ T[..., :3, 3:4])[..., 0]
    out[..., 3, 3] = 1.0
    return out


def select_pairs(
    model: ColmapModel,
    min_covisible: int = 100,
    min_rot_deg: float = 0.0,
    max_rot_deg: float = 180.0,
    max_pairs: int | None = None,
    seed: int = 0,
) -> dict[str, np.ndarray]:
    """The image pairs of a model with at least ``min_covisible`` shared 3D points and a GT
    rotation in [``min_rot_deg``, ``max_rot_deg``], then a seeded subsample of
    ``max_pairs`` (:func:`twoview.data.pairs_file.subsample`).

    Images are ordered by name; ``im0`` is the first of a pair in that order, and pairs come
    sorted by ``(im0, im1)``.

    Returns:
        The keys of :func:`twoview.data.pairs_file.read_pairs_file`, for M pairs: ``im0``,
        ``im1``: (M,) str; ``K0``, ``K1``: (M, 3, 3); ``T_0to1``: (M, 4, 4); ``rot_deg``:
        (M,); plus ``covisible``: (M,) int64 shared 3D points.

    Raises:
        ValueError: a non-pinhole camera among the selected images, or no pair selected.
    """
    if int(min_covisible) < 1:
        raise UsageError(f"min_covisible must be >= 1, got {min_covisible}")
    if float(min_rot_deg) > float(max_rot_deg):
        raise UsageError(f"min_rot_deg ({min_rot_deg:g}) > max_rot_deg ({max_rot_deg:g})")
    ids = sorted(model.images, key=lambda i: model.images[i].name)
    C = covisibility(model, ids)
    keep = (C.row < C.col) & (C.data >= int(min_covisible))
    a, b, count = C.row[keep], C.col[keep], C.data[keep]
    order = np.lexsort((b, a))
    a, b, count = a[order], b[order], count[order]
    poses = np.stack([world_to_camera(model.images[i]) for i in ids]) if ids else None
    T = poses[b] @ _inverse_rigid(poses[a]) if a.size else np.zeros((0, 4, 4))
    rot = rotation_deg(T)
    ok = (rot >= float(min_rot_deg)) & (rot <= float(max_rot_deg))
    a, b, count, T, rot = a[ok], b[ok], count[ok], T[ok], rot[ok]
    if a.size == 0:
        raise UsageError(f"{model.path}: no image pair has >= {min_covisible} covisible "
                         f"points and a rotation in [{min_rot_deg:g}, {max_rot_deg:g}] deg")
    pick = subsample(a.size, max_pairs, seed)
    a, b, count, T, rot = a[pick], b[pick], count[pick], T[pick], rot[pick]
    images = [model.images[i] for i in ids]
    K = {}
    for k in np.union1d(a, b):
        K[int(k)] = camera_matrix(model.cameras[images[k].camera_id])
    return {
        "im0": np.array([images[k].name for k in a], dtype=np.str_),
        "im1": np.array([images[k].name for k in b], dtype=np.str_),
        "K0": np.stack([K[int(k)] for k in a]),
        "K1": np.stack([K[int(k)] for k in b]),
        "T_0to1": T,
        "rot_deg": rot,
        "covisible": count.astype(np.int64),
    }
