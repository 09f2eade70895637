"""Scene sampling and small numpy geometry helpers for the synthetic two-view dataset.

Conventions: ``x ~ K X``; ``X1 = R X0 + t``; ``x1^T F x0 = 0`` with ``F = K1^-T [t]x R K0^-1``;
pixels ``(u, v)`` in ``[0, W) x [0, H)``. All randomness comes from an explicit
``numpy.random.Generator``.
"""

from __future__ import annotations

import math
from typing import TYPE_CHECKING

import numpy as np

if TYPE_CHECKING:  # pragma: no cover
    from twoview.data.synthetic_config import SyntheticConfig


# --------------------------------------------------------------------------- geometry helpers
def homogeneous(x: np.ndarray) -> np.ndarray:
    """Append a column of ones.

    Args:
        x: (N, 2) points.

    Returns:
        (N, 3) homogeneous points.
    """
    return np.concatenate([x, np.ones((x.shape[0], 1), dtype=x.dtype)], axis=1)


def project(points: np.ndarray, K: np.ndarray) -> np.ndarray:
    """Pinhole projection ``x ~ K X``.

    Args:
        points: (N, 3) points in the camera frame (z > 0 expected).
        K: (3, 3) intrinsics.

    Returns:
        (N, 2) pixel coordinates.
    """
    x = points @ K.T
    return x[:, :2] / x[:, 2:3]


def inside_image(x: np.ndarray, image_size: tuple[int, int], margin: float = 0.0) -> np.ndarray:
    """Whether pixels lie in ``[margin, W - margin) x [margin, H - margin)``.

    Args:
        x: (N, 2) pixel coordinates (u, v).
        image_size: (H, W).
        margin: border in pixels.

    Returns:
        (N,) bool.
    """
    h, w = image_size
    return (
        (x[:, 0] >= margin) & (x[:, 0] < w - margin) & (x[:, 1] >= margin) & (x[:, 1] < h - margin)
    )


def unit_vector(rng: np.random.Generator) -> np.ndarray:
    """A direction drawn uniformly on the unit sphere, shape (3,)."""
    v = rng.normal(size=3)
    return v / max(float(np.linalg.norm(v)), 1e-12)


def axis_angle_to_matrix(axis: np.ndarray, angle: float) -> np.ndarray:
    """Rodrigues' formula.

    Args:
        axis: (3,) rotation axis (normalised here).
        angle: rotation angle in radians.

    Returns:
        (3, 3) rotation matrix.
    """
    n = float(np.linalg.norm(axis))
    if n < 1e-12:
        return np.eye(3)
    k = skew(axis / n)
    return np.eye(3) + np.sin(angle) * k + (1.0 - np.cos(angle)) * (k @ k)


def rotation_angle_deg(R: np.ndarray) -> float:
    """Angle of a (3, 3) rotation matrix in degrees."""
    c = (np.trace(R) - 1.0) / 2.0
    return float(np.degrees(np.arccos(np.clip(c, -1.0, 1.0))))


def skew(v: np.ndarray) -> np.ndarray:
    """Cross-product matrix ``[v]x`` of a (3,) vector, shape (3, 3)."""
    return np.array([[0.0, -v[2], v[1]], [v[2], 0.0, -v[0]], [-v[1], v[0], 0.0]])


def fundamental_from_pose(
    R: np.ndarray, t: np.ndarray, K0: np.ndarray, K1: np.ndarray
) -> np.ndarray:
    """``F = K1^-T [t]x R K0^-1``, unnormalised, so that ``x1^T F x0 = 0``.

    Args:
        R: (3, 3) rotation of camera-0 coordinates into camera 1.
        t: (3,) translation, ``X1 = R X0 + t``.
        K0: (3, 3) intrinsics of camera 0.
        K1: (3, 3) intrinsics of camera 1.

    Returns:
        (3, 3) fundamental matrix.
    """
    return np.linalg.inv(K1).T @ skew(t) @ R @ np.linalg.inv(K0)


def sampson_distance(F: np.ndarray, x0: np.ndarray, x1: np.ndarray) -> np.ndarray:
    """Sampson distance (first-order geometric error, in pixels) of matches under F.

    Args:
        F: (3, 3) fundamental matrix with ``x1^T F x0 = 0``.
        x0: (N, 2) pixels in image 0.
        x1: (N, 2) pixels in image 1.

    Returns:
        (N,) non-negative distances.
    """
    x0h, x1h = homogeneous(x0), homogeneous(x1)
    fx0 = x0h @ F.T
    ftx1 = x1h @ F
    num = np.sum(x1h * fx0, axis=1)
    den = fx0[:, 0] ** 2 + fx0[:, 1] ** 2 + ftx1[:, 0] ** 2 + ftx1[:, 1] ** 2
    return np.abs(num) / np.sqrt(np.maximum(den, 1e-300))


# --------------------------------------------------------------------------- scene sampling
def sample_intrinsics(rng: np.random.Generator, cfg: SyntheticConfig, focal: float) -> np.ndarray:
    """(3, 3) intrinsics: ``fx = focal``, jittered ``fy``, principal point near the centre."""
    h, w = cfg.image_size
    fy = focal * (1.0 + rng.uniform(-cfg.aspect_jitter, cfg.aspect_jitter))
    cx = w / 2.0 + rng.uniform(-1.0, 1.0) * cfg.principal_jitter * w
    cy = h / 2.0 + rng.uniform(-1.0, 1.0) * cfg.principal_jitter * h
    return np.array([[focal, 0.0, cx], [0.0, fy, cy], [0.0, 0.0, 1.0]])


def sample_pose(
    rng: np.random.Generator, cfg: SyntheticConfig, centre_depth: float
) -> tuple[np.ndarray, np.ndarray]:
    """Relative pose: camera 1 in a random direction, ``|t|`` in ``baseline``, aimed at the scene.

    The optical axis of camera 1 points at a jittered scene centre ``(0, 0, centre_depth)``
    (camera-0 frame), after a random roll about it; draws with a total rotation above
    ``max_rotation_deg`` are rejected.

    Args:
        rng: random generator.
        cfg: dataset config.
        centre_depth: depth of the scene centre in camera 0.

    Returns:
        ``(R, t)``: (3, 3) and (3,), with ``X1 = R X0 + t``.
    """
    max_rot = math.radians(cfg.max_rotation_deg)
    ez = np.array([0.0, 0.0, 1.0])
    for _ in range(64):
        centre = unit_vector(rng) * rng.uniform(*cfg.baseline)  # camera-1 centre, cam-0 frame
        target = np.array([0.0, 0.0, centre_depth])
        target += rng.normal(size=3) * np.array([0.1, 0.1, 0.05]) * centre_depth
        axis_z = target - centre
        axis_z /= np.linalg.norm(axis_z)
        cross = np.cross(ez, axis_z)
        tilt = math.atan2(float(np.linalg.norm(cross)), float(axis_z @ ez))
        q = axis_angle_to_matrix(cross, tilt) @ axis_angle_to_matrix(
            ez, rng.uniform(-max_rot, max_rot)
        )  # camera-1 axes in camera-0 coordinates: tilt after a roll about the optical axis
        if rotation_angle_deg(q) <= cfg.max_rotation_deg:
            return q.T, -q.T @ centre
    # Practically unreachable for sane configs: pure translation.
    centre = unit_vector(rng) * cfg.baseline[0]
    return np.eye(3), -centre


def sample_structure(
    rng: np.random.Generator, cfg: SyntheticConfig, k0_inv: np.ndarray, centre_depth: float
) -> dict[str, np.ndarray]:
    """Scene structure: 1-3 planes plus a volume holding 30-60 % of the points.

    The volume keeps the points off any single plane (no critical configuration for F).

    Args:
        rng: random generator.
        cfg: dataset config.
        k0_inv: (3, 3) inverse intrinsics of camera 0.
        centre_depth: depth of the scene centre in camera 0.

    Returns:
        dict with plane ``normals`` (P, 3) and ``offsets`` (P,) (``n . X = offset``),
        component ``cum_probs`` (P + 1,) (volume first) and the volume depth range ``vol_depth``.
    """
    h, w = cfg.image_size
    d_lo, d_hi = cfg.depth_range
    n_planes = int(rng.integers(1, 4))
    uv = rng.uniform((0.2 * w, 0.2 * h), (0.8 * w, 0.8 * h), size=(n_planes, 2))
    depth = np.clip(rng.uniform(0.6, 1.5, size=n_planes) * centre_depth, d_lo, d_hi)
    anchors = homogeneous(uv) @ k0_inv.T * depth[:, None]
    normals = np.empty((n_planes, 3))
    for i in range(n_planes):  # tilt the fronto-parallel normal by up to 70 degrees
        tilt = axis_angle_to_matrix(
            np.array([*rng.normal(size=2), 0.0]), math.radians(rng.uniform(0.0, 70.0))
        )
        normals[i] = tilt @ np.array([0.0, 0.0, -1.0])
    vol_w = rng.uniform(0.3, 0.6)
    probs = np.concatenate([[vol_w], np.full(n_planes, (1.0 - vol_w) / n_planes)])
    return {
        "offsets": np.sum(normals * anchors, axis=1),
        "normals": normals,
        "cum_probs": np.cumsum(probs),
        "vol_depth": np.array(
            [max(d_lo, 0.6 * centre_depth), min(d_hi, 1.6 * centre_depth)], dtype=float
        ),
    }


def scene_candidates(
    rng: np.random.Generator,
    m: int,
    structure: dict[str, np.ndarray],
    k0_inv: np.ndarray,
    cfg: SyntheticConfig,
) -> tuple[np.ndarray, np.ndarray]:
    """Intersect ``m`` rays through uniform image-0 pixels with the structure.

    Returns:
        ``(X0, uv)``: camera-0 points with depth in ``depth_range`` and their pixels.
    """
    h, w = cfg.image_size
    d_lo, d_hi = cfg.depth_range
    uv = rng.uniform((0.0, 0.0), (float(w), float(h)), size=(m, 2))
    rays = homogeneous(uv) @ k0_inv.T  # z = 1
    comp = np.searchsorted(structure["cum_probs"][:-1], rng.random(m), side="right")
    depth = rng.uniform(*structure["vol_depth"], size=m)
    on_plane = comp > 0
    if on_plane.any():
        idx = comp[on_plane] - 1
        den = np.sum(rays[on_plane] * structure["normals"][idx], axis=1)
        with np.errstate(divide="ignore", invalid="ignore"):
            depth[on_plane] = structure["offsets"][idx] / den
    valid = np.isfinite(depth) & (depth >= d_lo) & (depth <= d_hi)
    return rays[valid] * depth[valid, None], uv[valid]


def visible_points(
    rng: np.random.Generator,
    n: int,
    structure: dict[str, np.ndarray],
    K0: np.ndarray,
    K1: np.ndarray,
    R: np.ndarray,
    t: np.ndarray,
    cfg: SyntheticConfig,
    margin: float,
    rate: float,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``n`` scene points in front of both cameras and inside both images (with ``margin``).

    Args:
        rng: random generator.
        n: number of points.
        structure: output of :func:`sample_structure`.
        K0: (3, 3) intrinsics of camera 0.
        K1: (3, 3) intrinsics of camera 1.
        R: (3, 3) rotation, ``X1 = R X0 + t``.
        t: (3,) translation.
        cfg: dataset config.
        margin: image border in pixels.
        rate: expected acceptance rate of a candidate (sizes the first batch).

    Returns:
        ``(X0, x0, x1)``: (n, 3) camera-0 points and their (n, 2) noise-free projections.
    """
    k0_inv = np.linalg.inv(K0)
    z_min = 0.2 * cfg.depth_range[0]
    got: list[tuple[np.ndarray, np.ndarray, np.ndarray]] = []
    total = 0
    for _ in range(50):
        if total >= n:
            break
        m = int(1.3 * (n - total) / max(rate, 0.05)) + 32
        X0, uv = scene_candidates(rng, m, structure, k0_inv, cfg)
        X1 = X0 @ R.T + t
        front = X1[:, 2] > z_min
        X0, uv, X1 = X0[front], uv[front], X1[front]
        x1 = project(X1, K1)
        ok = inside_image(x1, cfg.image_size, margin) & inside_image(uv, cfg.image_size, margin)
        got.append((X0[ok], uv[ok], x1[ok]))
        total += int(ok.sum())
        rate = max(int(ok.sum()) / m, 0.05)
    if total < n:
        raise RuntimeError("synthetic scene: could not sample enough co-visible points")
    X0, x0, x1 = (np.concatenate(parts)[:n] for parts in zip(*got, strict=True))
    return X0, x0, x1


def add_noise(
    rng: np.random.Generator, x: np.ndarray, sigma: float, image_size: tuple[int, int]
) -> np.ndarray:
    """Add isotropic Gaussian noise (std ``sigma`` px) to (N, 2) pixels, clipped to the image."""
    h, w = image_size
    upper = np.nextafter(np.array([w, h], dtype=float), 0.0)
    return np.clip(x + rng.normal(size=x.shape) * sigma, 0.0, upper)
