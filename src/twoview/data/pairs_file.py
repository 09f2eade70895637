"""The pairs file of :class:`~twoview.data.CalibratedPairs`: read, validate, write.

A pairs file holds one row per pair (other keys or columns are ignored):

* ``im0``, ``im1``: str (N,), image paths relative to the images folder;
* ``K0``, ``K1``: (N, 3, 3) intrinsics valid at the stored image resolution, with pixel
  centres at integer coordinates (OpenCV's convention);
* ``T_0to1``: (N, 4, 4) rigid transform from camera 0 to camera 1 (``X1 = R X0 + t``);
* optional ``scene``: str (N,); optional ``rot_deg``: (N,) the GT rotation angle in degrees
  (computed from ``T_0to1`` when absent).

Formats, by the file's suffix:

* ``.npz``: the arrays above (K and T float64).
* ``.json``: a list of objects with those keys. K is ``[fx, fy, cx, cy]``, 9 numbers
  (row-major) or a nested 3x3 list; T is 16 numbers (row-major) or a nested 4x4 list.
* ``.csv``: a header row naming the columns, then one row per pair. A K or T cell holds the
  same numbers separated by spaces (``"fx fy cx cy"`` or 9 numbers; 16 for T).

Which file (:func:`find_pairs_file`): ``pairs_file`` (relative to the folder, or absolute)
when given, else the one of ``pairs.npz``, ``pairs.json`` and ``pairs.csv`` the folder
holds; none, or more than one, is an error.

Every row is validated (:func:`read_pairs_file`): K upper triangular with last row
``0 0 1`` and positive focal lengths; T finite with last row ``0 0 0 1`` and an orthonormal
R of determinant 1 (within :data:`RIGID_TOL`). Each problem raises one ``ValueError``
(``FileNotFoundError`` for a missing file) naming the file and, for a bad row, the pair.
"""

from __future__ import annotations

import csv
import json
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from twoview.errors import UsageError

__all__ = ["PAIRS_FILES", "REQUIRED", "RIGID_TOL", "find_pairs_file", "read_pairs_file",
           "rotation_deg", "subsample", "write_pairs_npz"]

PAIRS_FILES = ("pairs.npz", "pairs.json", "pairs.csv")
"""The names a folder's pairs file may have, when ``pairs_file`` is not given."""

REQUIRED = ("im0", "im1", "K0", "K1", "T_0to1")
"""The keys every pairs file has."""
RIGID_TOL = 1e-5
"""Largest ``|R^T R - I|`` entry and ``|det R - 1|`` a ``T_0to1`` may have."""


def rotation_deg(T: np.ndarray) -> np.ndarray:
    """Rotation angles in degrees of (N, 4, 4) (or (N, 3, 3)) transforms; returns (N,)."""
    R = np.asarray(T, dtype=np.float64)[..., :3, :3]
    cos = (np.trace(R, axis1=-2, axis2=-1) - 1.0) / 2.0
    return np.degrees(np.arccos(np.clip(cos, -1.0, 1.0)))


def subsample(n: int, max_pairs: int | None, seed: int) -> np.ndarray:
    """The indices a seeded subsample keeps: all ``n`` when ``max_pairs`` is None or at
    least ``n``, else ``sorted(default_rng(seed).choice(n, max_pairs, replace=False))``.

    Returns:
        (M,) int64 sorted indices into ``range(n)``.
    """
    if max_pairs is None or int(max_pairs) >= n:
        return np.arange(n)
    if int(max_pairs) < 1:
        raise UsageError(f"max_pairs must be >= 1 or null, got {max_pairs}")
    rng = np.random.default_rng(int(seed))
    return np.sort(rng.choice(n, size=int(max_pairs), replace=False)).astype(np.int64)


def find_pairs_file(root: Path, pairs_file: str | Path | None = None) -> Path:
    """The pairs file of ``root``: ``pairs_file`` (relative to ``root`` or absolute), else
    the single one of :data:`PAIRS_FILES` in ``root``.

    Raises:
        FileNotFoundError: the file is absent, or the folder holds none of them.
        ValueError: the folder holds several of them and ``pairs_file`` is not given.
    """
    if pairs_file is not None and str(pairs_file).strip():
        path = Path(pairs_file).expanduser()
        path = path if path.is_absolute() else root / path
        if not path.is_file():
            raise FileNotFoundError(f"pairs file not found: {path}")
        return path
    found = [root / name for name in PAIRS_FILES if (root / name).is_file()]
    if not found:
        raise FileNotFoundError(f"{root}: no pairs file (expected one of "
                                f"{', '.join(PAIRS_FILES)}, or set pairs_file)")
    if len(found) > 1:
        raise UsageError(f"{root}: several pairs files ({', '.join(p.name for p in found)}); "
                         "choose one with pairs_file")
    return found[0]


def _numbers(value: Any, path: Path, row: int, key: str) -> np.ndarray:
    try:
        if isinstance(value, str):
            value = value.replace(",", " ").split()
        return np.asarray(value, dtype=np.float64)
    except (TypeError, ValueError):
        raise UsageError(f"{path}: pair {row}: {key} is not a list of numbers: "
                         f"{str(value)[:60]!r}") from None


def _intrinsics(value: Any, path: Path, row: int, key: str) -> np.ndarray:
    a = _numbers(value, path, row, key)
    if a.size == 4 and a.ndim == 1:
        fx, fy, cx, cy = a
        return np.array([[fx, 0.0, cx], [0.0, fy, cy], [0.0, 0.0, 1.0]])
    if a.size == 9 and a.ndim in (1, 2):
        return a.reshape(3, 3)
    raise UsageError(f"{path}: pair {row}: {key} must be fx, fy, cx, cy or 3x3 (9 numbers), "
                     f"got {a.size} numbers")


def _transform(value: Any, path: Path, row: int) -> np.ndarray:
    a = _numbers(value, path, row, "T_0to1")
    if a.size != 16 or a.ndim not in (1, 2):
        raise UsageError(f"{path}: pair {row}: T_0to1 must be 4x4 (16 numbers), "
                         f"got {a.size} numbers")
    return a.reshape(4, 4)


def _from_records(records: Sequence[Mapping[str, Any]], path: Path) -> dict[str, np.ndarray]:
    """Row dicts (JSON objects, CSV rows) -> the arrays of :func:`read_pairs_file`."""
    if not records:
        raise UsageError(f"{path}: no pairs")
    optional = [k for k in ("scene", "rot_deg") if k in records[0]]
    out: dict[str, list[Any]] = {k: [] for k in (*REQUIRED, *optional)}
    for i, rec in enumerate(records):
        if not isinstance(rec, Mapping):
            raise UsageError(f"{path}: pair {i} is not an object with keys {', '.join(REQUIRED)}")
        for key in (*REQUIRED, *optional):
            if key not in rec or rec[key] is None or rec[key] == "":
                raise UsageError(f"{path}: pair {i}: missing key '{key}'")
        out["im0"].append(str(rec["im0"]))
        out["im1"].append(str(rec["im1"]))
        out["K0"].append(_intrinsics(rec["K0"], path, i, "K0"))
        out["K1"].append(_intrinsics(rec["K1"], path, i, "K1"))
        out["T_0to1"].append(_transform(rec["T_0to1"], path, i))
        if "scene" in out:
            out["scene"].append(str(rec["scene"]))
        if "rot_deg" in out:
            out["rot_deg"].append(float(_numbers(rec["rot_deg"], path, i, "rot_deg").ravel()[0]))
    arrays = {k: np.asarray(v) for k, v in out.items()}
    for key in ("im0", "im1", "scene"):
        if key in arrays:
            arrays[key] = arrays[key].astype(np.str_)
    return arrays


def _read_npz(path: Path) -> dict[str, np.ndarray]:
    try:
        with np.load(path, allow_pickle=False) as z:
            data = {k: np.asarray(z[k]) for k in z.files if k in (*REQUIRED, "scene", "rot_deg")}
    except ValueError as err:  # object arrays, or not an npz at all
        raise UsageError(f"{path}: not a readable npz of plain arrays ({err})") from None
    for key in REQUIRED:
        if key not in data:
            raise UsageError(f"{path}: missing key '{key}' (needs {', '.join(REQUIRED)})")
    for key in ("im0", "im1", "scene"):
        if key in data:
            if data[key].dtype.kind not in "US":
                raise UsageError(f"{path}: '{key}' must be an array of str, got "
                                 f"{data[key].dtype}")
            data[key] = data[key].astype(np.str_)
    return data


def _read_json(path: Path) -> dict[str, np.ndarray]:
    try:
        records = json.loads(path.read_text())
    except json.JSONDecodeError as err:
        raise UsageError(f"{path}: not valid JSON ({err})") from None
    if not isinstance(records, list):
        raise UsageError(f"{path}: expected a list of pair objects, got {type(records).__name__}")
    return _from_records(records, path)


def _read_csv(path: Path) -> dict[str, np.ndarray]:
    with open(path, newline="") as fh:
        reader = csv.DictReader(fh, skipinitialspace=True)
        missing = [k for k in REQUIRED if k not in (reader.fieldnames or [])]
        if reader.fieldnames and missing:
            raise UsageError(f"{path}: the header lacks column(s) {', '.join(missing)} "
                             f"(needs {', '.join(REQUIRED)})")
        records = [row for row in reader if any((v or "").strip() for v in row.values())]
    return _from_records(records, path)


def read_pairs_file(path: str | Path) -> dict[str, np.ndarray]:
    """Read and validate a pairs file (``.npz``, ``.json`` or ``.csv``; module docstring).

    Returns:
        ``im0``, ``im1``: (N,) str; ``K0``, ``K1``: (N, 3, 3) float64; ``T_0to1``:
        (N, 4, 4) float64; ``scene``: (N,) str and ``rot_deg``: (N,) float64 when the
        file has them.

    Raises:
        FileNotFoundError: the file is absent.
        ValueError: an unknown suffix or bad content (one line naming the file).
    """
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"pairs file not found: {path}")
    readers = {".npz": _read_npz, ".json": _read_json, ".csv": _read_csv}
    if path.suffix.lower() not in readers:
        raise UsageError(f"{path}: unknown pairs file type (use .npz, .json or .csv)")
    data = readers[path.suffix.lower()](path)
    _validate(data, path)
    return data


def _validate(data: dict[str, np.ndarray], path: Path) -> None:
    n = len(data["im0"])
    if n == 0:
        raise UsageError(f"{path}: no pairs")
    for key, value in data.items():
        if len(value) != n:
            raise UsageError(f"{path}: '{key}' has {len(value)} rows, 'im0' has {n}")
    for key, shape in (("K0", (3, 3)), ("K1", (3, 3)), ("T_0to1", (4, 4))):
        if data[key].shape != (n, *shape):
            raise UsageError(f"{path}: '{key}' must be (N, {shape[0]}, {shape[1]}), got "
                             f"{data[key].shape}")
        data[key] = data[key].astype(np.float64)
    if "rot_deg" in data:
        data["rot_deg"] = data["rot_deg"].astype(np.float64).reshape(n)
        if not np.isfinite(data["rot_deg"]).all():
            raise UsageError(f"{path}: 'rot_deg' is not finite")

    def fail(rows: np.ndarray, what: str) -> None:
        i = int(np.flatnonzero(rows)[0])
        raise UsageError(f"{path}: pair {i} ({data['im0'][i]}, {data['im1'][i]}): {what}")

    for key in ("im0", "im1"):
        names = data[key]
        bad = np.array([not s.strip() or Path(s).is_absolute() for s in names])
        if bad.any():
            fail(bad, f"{key} must be a non-empty path relative to the images folder")
    for key in ("K0", "K1"):
        K = data[key]
        fail_at = ~np.isfinite(K).all(axis=(1, 2))
        if fail_at.any():
            fail(fail_at, f"{key} is not finite")
        form = np.abs(K[:, 2] - [0.0, 0.0, 1.0]).max(1) + np.abs(K[:, 1, 0])
        if (form > 1e-9).any():
            fail(form > 1e-9, f"{key} is not an intrinsic matrix [[fx, s, cx], [0, fy, cy], "
                              "[0, 0, 1]]")
        focal = (K[:, 0, 0] <= 0) | (K[:, 1, 1] <= 0)
        if focal.any():
            i = int(np.flatnonzero(focal)[0])
            fail(focal, f"{key} has a non-positive focal length (fx={K[i, 0, 0]:g}, "
                        f"fy={K[i, 1, 1]:g})")
    T = data["T_0to1"]
    if not np.isfinite(T).all():
        fail(~np.isfinite(T).all(axis=(1, 2)), "T_0to1 is not finite")
    last = np.abs(T[:, 3] - [0.0, 0.0, 0.0, 1.0]).max(1) > 1e-9
    if last.any():
        fail(last, "T_0to1 is not rigid: its last row is not 0 0 0 1")
    R = T[:, :3, :3]
    ortho = np.abs(np.einsum("nji,njk->nik", R, R) - np.eye(3)).max(axis=(1, 2))
    if (ortho > RIGID_TOL).any():
        i = int(np.argmax(ortho > RIGID_TOL))
        fail(ortho > RIGID_TOL, f"T_0to1 is not rigid: R is not orthonormal "
                                f"(|R^T R - I| = {ortho[i]:.1e} > {RIGID_TOL:g})")
    det = np.abs(np.linalg.det(R) - 1.0) > RIGID_TOL
    if det.any():
        fail(det, "T_0to1 is not rigid: det R is not 1 (a reflection)")


def write_pairs_npz(path: str | Path, pairs: Mapping[str, Any]) -> Path:
    """Validate ``pairs`` (the keys of :func:`read_pairs_file`, plus any extras) and write
    them as an npz that :class:`~twoview.data.CalibratedPairs` reads. Returns the path written."""
    path = Path(path)
    arrays = {k: np.asarray(v) for k, v in pairs.items()}
    for key in ("im0", "im1", "scene"):
        if key in arrays:
            arrays[key] = arrays[key].astype(np.str_)
    missing = [k for k in REQUIRED if k not in arrays]
    if missing:
        raise UsageError(f"{path}: missing key(s) {', '.join(missing)}")
    _validate(arrays, path)
    path.parent.mkdir(parents=True, exist_ok=True)
    np.savez(path, **arrays)
    return path
