"""Wide-rotation camera pairs for rendered rooms: camera 1 orbits a point camera 0 looks at.

:func:`twoview.data.rendered.sample_cameras` moves the second camera by a short baseline and
turns it by a few degrees, so its relative rotations stay small. :func:`sample_orbit_cameras`
covers a rotation range such as 5-60 degrees instead: both cameras look at one target point
and camera 1 sits on a circle about it, turned by the sampled angle about a near-vertical
axis, so the views keep overlapping. Candidates are rejected until both cameras stand inside
the room and outside the boxes, and enough of view 0 is visible in view 1 (checked on a coarse
pixel grid with :func:`twoview.data.rendered.cast_rays`). Conventions as in
:mod:`twoview.data.rendered`; deterministic in the generator passed in.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from twoview.data.rendered_scene import ROOM_PLANES, Scene, _look_at, _rot, cast_rays
from twoview.errors import UsageError

__all__ = ["relative_rotation_deg", "sample_orbit_cameras"]

_MARGIN = 0.3  # metres between a camera and the room's walls
_GRID = (9, 12)  # coarse pixel grid of the visibility checks


def relative_rotation_deg(T0: np.ndarray, T1: np.ndarray) -> float:
    """Angle in degrees of the relative rotation of two (4, 4) world-to-camera poses."""
    R = T1[:3, :3] @ T0[:3, :3].T
    return float(np.rad2deg(np.arccos(np.clip((np.trace(R) - 1) / 2, -1.0, 1.0))))


def sample_intrinsics(rng: np.random.Generator,
                      image_size: Sequence[int]) -> tuple[np.ndarray, np.ndarray]:
    """K0, K1 (3, 3) of a rendered pair: a focal length of 0.8-1.1 image widths, the
    principal point within 3 px of the centre, view 1's focal lengths within 5 % of view 0's."""
    h, w = int(image_size[0]), int(image_size[1])
    f = rng.uniform(0.8, 1.1) * w
    K0 = np.array([[f, 0, (w - 1) / 2 + rng.uniform(-3, 3)],
                   [0, f, (h - 1) / 2 + rng.uniform(-3, 3)], [0, 0, 1]])
    K1 = K0.copy()
    K1[:2, :2] *= rng.uniform(0.95, 1.05)
    return K0, K1


def _pose(R: np.ndarray, c: np.ndarray) -> np.ndarray:
    T = np.eye(4)
    T[:3, :3], T[:3, 3] = R, -R @ c
    return T


def _grid(image_size: Sequence[int]) -> np.ndarray:
    h, w = image_size
    ys, xs = np.meshgrid(np.linspace(0, h - 1, _GRID[0]), np.linspace(0, w - 1, _GRID[1]),
                         indexing="ij")
    return np.stack([xs.ravel(), ys.ravel()], 1)


def _room_ok(scene: Scene, K: np.ndarray, T: np.ndarray, pixels: np.ndarray,
             min_room_frac: float) -> tuple[bool, np.ndarray]:
    """Whether a camera sees enough of the room's walls (not inside or against a box)."""
    depth, plane, _ = cast_rays(scene, K, T, pixels)
    ok = bool((depth > 0).all() and depth.min() > _MARGIN
              and np.mean((plane >= 0) & (plane < ROOM_PLANES)) >= min_room_frac)
    return ok, depth


def _overlap(scene: Scene, K0: np.ndarray, K1: np.ndarray, T0: np.ndarray, T1: np.ndarray,
             pixels: np.ndarray, depth0: np.ndarray, image_size: Sequence[int]) -> float:
    """Fraction of the grid pixels of view 0 that are visible (not occluded) in view 1."""
    rays = np.concatenate([pixels, np.ones((len(pixels), 1))], 1) @ np.linalg.inv(K0).T
    X0 = rays * depth0[:, None]
    T01 = T1 @ np.linalg.inv(T0)
    X1 = X0 @ T01[:3, :3].T + T01[:3, 3]
    front = X1[:, 2] > 1e-3
    x1 = (X1 @ K1.T)[:, :2] / np.where(front, X1[:, 2], 1.0)[:, None]
    h, w = image_size
    inside = front & (x1[:, 0] >= 0) & (x1[:, 0] <= w - 1) & (x1[:, 1] >= 0) & (x1[:, 1] <= h - 1)
    if not inside.any():
        return 0.0
    d1, _, _ = cast_rays(scene, K1, T1, x1[inside])
    visible = np.abs(d1 - X1[inside, 2]) <= 1e-2 * X1[inside, 2]
    return float(visible.sum()) / len(pixels)


def sample_orbit_cameras(
    rng: np.random.Generator, scene: Scene, image_size: Sequence[int],
    rotation_deg: Sequence[float] = (5.0, 60.0), min_overlap: float = 0.3,
    min_room_frac: float = 0.3, max_tries: int = 1000,
    distance_ratio: Sequence[float] = (0.8, 1.2),
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Two cameras whose relative rotation is drawn uniformly from ``rotation_deg``.

    Args:
        rng: generator (the pair's stream).
        scene: the room (its first :data:`~twoview.data.rendered.ROOM_PLANES` planes are the
            floor, ceiling and walls, as :func:`~twoview.data.rendered.make_scene` builds it).
        image_size: (H, W).
        rotation_deg: (min, max) relative rotation in degrees, 0 <= min <= max <= 90.
        min_overlap: least fraction of view 0 (coarse grid) visible in view 1.
        min_room_frac: least fraction of each view showing the room's walls, floor or ceiling.
        max_tries: candidates drawn before giving up.
        distance_ratio: (min, max) of camera 1's distance to the target over camera 0's: a
            wider range adds scale change (forward motion).

    Returns:
        K0, K1: (3, 3); T0, T1: (4, 4) world-to-camera poses.

    Raises:
        ValueError: on a bad range, or when no candidate passes within ``max_tries``.
    """
    lo, hi = float(rotation_deg[0]), float(rotation_deg[1])
    if not 0.0 <= lo <= hi <= 90.0:
        raise UsageError(f"rotation_deg must satisfy 0 <= min <= max <= 90, got {[lo, hi]}")
    if not 0.0 < float(distance_ratio[0]) <= float(distance_ratio[1]):
        raise UsageError(f"distance_ratio must satisfy 0 < min <= max, got "
                         f"{list(distance_ratio)}")
    h, w = int(image_size[0]), int(image_size[1])
    K0, K1 = sample_intrinsics(rng, image_size)
    x_lo, y_floor, z_lo = scene.origin[0]
    x_hi, z_hi = x_lo + scene.extent[0, 0], z_lo + scene.extent[0, 1]
    y_ceil = scene.origin[1, 1]
    lower = np.array([x_lo, y_ceil, z_lo]) + _MARGIN
    upper = np.array([x_hi, y_floor, z_hi]) - _MARGIN
    pixels = _grid((h, w))
    for _ in range(int(max_tries)):
        angle = np.deg2rad(rng.uniform(lo, hi))
        target = np.array([rng.uniform(0.5 * x_lo, 0.5 * x_hi), rng.uniform(-0.3, 0.6),
                           rng.uniform(1.0, z_hi - 1.0)])
        yaw0, pitch0 = rng.uniform(-0.6, 0.6), rng.uniform(-0.25, 0.15)
        back = np.array([np.sin(yaw0) * np.cos(pitch0), np.sin(pitch0),
                         -np.cos(yaw0) * np.cos(pitch0)])
        c0 = target + rng.uniform(1.5, 4.0) * back
        axis = np.array([0.0, 1.0, 0.0]) + 0.3 * rng.normal(size=3)
        sign = 1.0 if rng.uniform() < 0.5 else -1.0
        c1 = target + rng.uniform(*distance_ratio) * (_rot(axis, sign * angle) @ (c0 - target))
        if not ((c0 > lower).all() and (c0 < upper).all() and (c1 > lower).all()
                and (c1 < upper).all()):
            continue
        R0 = _look_at(c0, target + rng.uniform(-0.2, 0.2, 3), rng.uniform(-0.08, 0.08))
        R1 = _look_at(c1, target + rng.uniform(-0.2, 0.2, 3), rng.uniform(-0.08, 0.08))
        T0, T1 = _pose(R0, c0), _pose(R1, c1)
        if not lo <= relative_rotation_deg(T0, T1) <= hi:
            continue
        ok0, depth0 = _room_ok(scene, K0, T0, pixels, min_room_frac)
        ok1, _ = _room_ok(scene, K1, T1, pixels, min_room_frac)
        if ok0 and ok1 and _overlap(scene, K0, K1, T0, T1, pixels, depth0,
                                    (h, w)) >= min_overlap:
            return K0, K1, T0, T1
    raise UsageError(f"sample_orbit_cameras: no camera pair with rotation in {[lo, hi]} deg "
                     f"and overlap >= {min_overlap} in {max_tries} tries")
