"""Rendered rooms: textured rectangles, ray casting and inverse-mapping rendering.

The scene half of :mod:`twoview.data.rendered` (which holds the dataset and re-exports these
names): :func:`make_scene` builds a closed box-shaped room with 1-3 boxes, every face textured
with a grayscale scikit-image sample image; :func:`cast_rays` intersects pixel rays with the
planes; :func:`render_view` renders an image, its depth and its validity mask. Conventions as
in :mod:`twoview.data.rendered`.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from functools import lru_cache

import cv2
import numpy as np

from twoview.errors import UsageError

__all__ = ["ROOM_PLANES", "TEXTURE_NAMES", "Scene", "cast_rays", "face_texture", "make_scene",
           "render_view", "shading", "texture_indices"]

TEXTURE_NAMES = ("astronaut", "camera", "coffee", "chelsea", "brick", "grass", "gravel",
                 "rocket", "moon", "text", "coins", "page", "hubble_deep_field",
                 "immunohistochemistry", "clock")
"""scikit-image sample images (bundled, no download) used as textures."""

ROOM_PLANES = 6
"""The first planes of every scene: floor, ceiling, back, front, left and right wall."""
_NEAR = 1e-3


def texture_indices(textures: Sequence[str] | None) -> tuple[int, ...]:
    """Indices into :data:`TEXTURE_NAMES` of the named textures (None: all of them).

    Raises:
        ValueError: on an unknown, repeated or empty list of names.
    """
    if textures is None:
        return tuple(range(len(TEXTURE_NAMES)))
    names = [str(t) for t in textures]
    unknown = sorted(set(names) - set(TEXTURE_NAMES))
    if unknown or not names or len(set(names)) != len(names):
        raise UsageError(f"textures: expected distinct names from {list(TEXTURE_NAMES)}, "
                         f"got {names}")
    return tuple(TEXTURE_NAMES.index(n) for n in names)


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
        period: (P,) texels of a square tile of the texture repeated over the face (a
            periodic texture), 0 for the texture itself; None: no face is tiled.
    """

    origin: np.ndarray
    axis_u: np.ndarray
    axis_v: np.ndarray
    extent: np.ndarray
    texture: np.ndarray
    density: np.ndarray
    offset: np.ndarray
    gain: np.ndarray
    period: np.ndarray | None = None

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


def make_scene(rng: np.random.Generator, textures: Sequence[int] | None = None) -> Scene:
    """A random room with 1-3 boxes; the cameras live near the world origin.

    Room: x in [-wx, wx], y in [-ceil, floor] (y down), z in [-3, depth]. ``textures``:
    the indices into :data:`TEXTURE_NAMES` the faces draw from (None: all; the same draws).
    """
    allowed = np.arange(len(TEXTURE_NAMES)) if textures is None else np.asarray(textures)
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
        texture=allowed[rng.integers(0, len(allowed), p)],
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


def face_texture(scene: Scene, p: int) -> tuple[np.ndarray, int]:
    """The image face ``p`` samples and the remap border mode: its texture (mirrored at the
    border), or for a tiled face the (period, period) tile cut at its offset, wrapped."""
    texture = _textures()[scene.texture[p]]
    period = 0 if scene.period is None else int(scene.period[p])
    if period <= 0:
        return texture, cv2.BORDER_REFLECT_101
    h, w = texture.shape
    period = min(period, h, w)
    y0, x0 = int(scene.offset[p, 1]) % (h - period + 1), int(scene.offset[p, 0]) % (w - period + 1)
    return np.ascontiguousarray(texture[y0:y0 + period, x0:x0 + period]), cv2.BORDER_WRAP


def shading(scene: Scene, K: np.ndarray, T_w2c: np.ndarray, pixels: np.ndarray,
            depth: np.ndarray, plane: np.ndarray, light: np.ndarray,
            ambient: float = 0.35) -> np.ndarray:
    """(N,) Lambertian shading of the hits by a point light at world ``light`` (3,):
    ``ambient + (1 - ambient) cos`` of the angle between the face normal (turned to the
    camera) and the direction to the light, 1 where nothing was hit."""
    R, t = T_w2c[:3, :3], T_w2c[:3, 3]
    centre = -R.T @ t
    rays = np.concatenate([pixels, np.ones((len(pixels), 1))], 1) @ np.linalg.inv(K).T
    X = centre + depth[:, None] * (rays @ R)
    hit = plane >= 0
    n = scene.normal[np.where(hit, plane, 0)]
    n = np.where(((centre - X) * n).sum(1, keepdims=True) < 0, -n, n)
    to_light = light - X
    cos = (n * to_light).sum(1) / np.maximum(np.linalg.norm(to_light, axis=1), 1e-9)
    return np.where(hit, ambient + (1.0 - ambient) * np.clip(cos, 0.0, 1.0), 1.0)


def render_view(scene: Scene, K: np.ndarray, T_w2c: np.ndarray, image_size: Sequence[int],
                light: np.ndarray | None = None
                ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Render one view by inverse mapping per plane.

    Args:
        scene: the planes; K: (3, 3); T_w2c: (4, 4) world-to-camera; image_size: (H, W).
        light: (3,) world position of a point light shading the faces (:func:`shading`);
            None: unshaded.

    Returns:
        image: (H, W) float32 in [0, 1]; depth: (H, W) float32 metres (0 where invalid);
        mask: (H, W) bool, True where a plane was hit.
    """
    h, w = int(image_size[0]), int(image_size[1])
    ys, xs = np.mgrid[0:h, 0:w]
    pixels = np.stack([xs.ravel(), ys.ravel()], 1).astype(np.float64)
    depth, plane, uv = cast_rays(scene, K, T_w2c, pixels)
    image = np.zeros(h * w, np.float32)
    for p in np.unique(plane[plane >= 0]):
        sel = np.flatnonzero(plane == p)
        tex_xy = np.zeros((-(-sel.size // 256) * 256, 2), np.float32)  # remap: < 32767 rows
        tex_xy[:sel.size] = uv[sel] * scene.density[p] + scene.offset[p]
        maps = tex_xy.reshape(-1, 256, 2)
        texture, border = face_texture(scene, p)
        vals = cv2.remap(texture, maps[..., 0], maps[..., 1], cv2.INTER_LINEAR,
                         borderMode=border)
        image[sel] = scene.gain[p, 0] * vals.ravel()[:sel.size] + scene.gain[p, 1]
    if light is not None:
        image *= shading(scene, K, T_w2c, pixels, depth, plane, light).astype(np.float32)
    image = np.clip(image, 0.0, 1.0).reshape(h, w)
    return image, depth.astype(np.float32).reshape(h, w), (plane >= 0).reshape(h, w)


