"""Hard rendered pairs: the conditions under which real matchers fail, with exact ground truth.

:class:`Hardness` is one knob per condition, each off at its neutral value, so an ablation
can switch any of them off:

* repeated structure: faces textured with a small tile of their texture repeated
  (``periodic_prob``, ``period_texels``), and copies of a box standing beside it
  (``box_copies``);
* low texture: near-uniform faces whose texture keeps only a few percent of its contrast
  (``low_texture_prob``, ``low_texture_contrast``); the sensor noise below then dominates;
* illumination change between the views: per-view gain and gamma (``gain``, ``gamma``),
  vignetting (``vignetting``), and a point light that moves between the two exposures
  (``light_move``, metres; the faces are Lambertian-shaded);
* blur, noise and compression: Gaussian and linear-motion blur (``blur_sigma``,
  ``motion_blur_px``), Gaussian noise (``noise_std``) and JPEG (``jpeg_quality``);
* wider viewpoint change: camera 1's distance to the target over camera 0's
  (``distance_ratio``; the rotation range is :class:`~twoview.data.RenderedTwoView`'s
  ``rotation_deg``);
* occluders: textured panels standing in front of either camera (``occluders``).

Every range ``(lo, hi)`` is drawn uniformly per pair (per view for the photometric ones).
The draws come from a stream of their own, so a dataset whose hardness is neutral renders
exactly the pairs it renders without one. Geometry (tiles, copies, occluders, the light's
shading) is part of the scene, so the depth maps, and the ground-truth matches drawn from
them, stay exact; the photometric effects act on the image only.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import asdict, dataclass, replace

import cv2
import numpy as np

from twoview.data.rendered_scene import ROOM_PLANES, Scene
from twoview.errors import UsageError

__all__ = ["Hardness", "add_box_copies", "add_occluders", "degrade", "harden_faces",
           "sample_light"]

Range = tuple[float, float]


def _range(name: str, value: Sequence[float], lo: float, hi: float | None = None) -> Range:
    a, b = float(value[0]), float(value[1])
    if not lo <= a <= b or (hi is not None and b > hi):
        bound = f"{lo} <= min <= max" + ("" if hi is None else f" <= {hi}")
        raise UsageError(f"Hardness.{name}: expected {bound}, got {[a, b]}")
    return a, b


@dataclass(frozen=True)
class Hardness:
    """The hardness knobs of a rendered pair (module docstring); the defaults are neutral.

    Args:
        periodic_prob: chance that a face is textured with a repeated tile.
        period_texels: (min, max) side of the tile, in texels.
        box_copies: (min, max) identical copies of the first box placed beside it.
        low_texture_prob: chance that a face is near-uniform.
        low_texture_contrast: (min, max) texture gain kept on such a face.
        gain, gamma: (min, max) per-view intensity gain and gamma (``(g I) ** gamma``).
        vignetting: (min, max) per-view falloff ``k``: ``1 - k (r / r_corner) ** 2``.
        light_move: how far (metres) the point light moves between the views; 0 leaves the
            faces unshaded.
        blur_sigma: (min, max) per-view Gaussian blur, pixels.
        motion_blur_px: (min, max) per-view length of a linear motion blur, pixels.
        noise_std: (min, max) per-view Gaussian noise std (intensities in [0, 1]).
        jpeg_quality: (min, max) per-view JPEG quality, or None for no compression.
        distance_ratio: (min, max) of camera 1's distance to the target over camera 0's.
        occluders: (min, max) panels standing 0.5-1.5 m in front of a random camera.
    """

    periodic_prob: float = 0.0
    period_texels: Range = (12.0, 40.0)
    box_copies: tuple[int, int] = (0, 0)
    low_texture_prob: float = 0.0
    low_texture_contrast: Range = (0.02, 0.08)
    gain: Range = (1.0, 1.0)
    gamma: Range = (1.0, 1.0)
    vignetting: Range = (0.0, 0.0)
    light_move: float = 0.0
    blur_sigma: Range = (0.0, 0.0)
    motion_blur_px: Range = (0.0, 0.0)
    noise_std: Range = (0.0, 0.0)
    jpeg_quality: Range | None = None
    distance_ratio: Range = (0.8, 1.2)
    occluders: tuple[int, int] = (0, 0)

    def __post_init__(self) -> None:
        for name in ("periodic_prob", "low_texture_prob"):
            if not 0.0 <= float(getattr(self, name)) <= 1.0:
                raise UsageError(f"Hardness.{name}: expected a probability, got "
                                 f"{getattr(self, name)}")
        if float(self.light_move) < 0:
            raise UsageError(f"Hardness.light_move: expected >= 0, got {self.light_move}")
        checks = {"period_texels": (2.0, None), "low_texture_contrast": (0.0, 1.0),
                  "gain": (1e-3, None), "gamma": (1e-3, None), "vignetting": (0.0, 1.0),
                  "blur_sigma": (0.0, None), "motion_blur_px": (0.0, None),
                  "noise_std": (0.0, None), "distance_ratio": (1e-3, None),
                  "box_copies": (0, None), "occluders": (0, None)}
        for name, (lo, hi) in checks.items():
            object.__setattr__(self, name, _range(name, getattr(self, name), lo, hi))
        for name in ("box_copies", "occluders"):
            object.__setattr__(self, name, tuple(int(v) for v in getattr(self, name)))
        if self.jpeg_quality is not None:
            object.__setattr__(self, "jpeg_quality",
                               _range("jpeg_quality", self.jpeg_quality, 1.0, 100.0))

    @property
    def neutral(self) -> bool:
        """True when no knob changes anything (every knob at its default)."""
        return self == Hardness()

    def as_dict(self) -> dict:
        return asdict(self)


def _uniform(rng: np.random.Generator, r: Sequence[float]) -> float:
    return float(r[0]) if r[0] == r[1] else float(rng.uniform(r[0], r[1]))


def harden_faces(scene: Scene, hardness: Hardness, rng: np.random.Generator) -> Scene:
    """The scene with some faces tiled (``periodic_prob``) and some near-uniform
    (``low_texture_prob``), drawn independently per face."""
    n = len(scene)
    periodic = rng.uniform(size=n) < hardness.periodic_prob
    period = np.where(periodic, rng.uniform(*hardness.period_texels, size=n), 0.0).round()
    low = rng.uniform(size=n) < hardness.low_texture_prob
    contrast = rng.uniform(*hardness.low_texture_contrast, size=n)
    gain = scene.gain.copy()
    level = gain[:, 0] * 0.5 + gain[:, 1]  # keep the face's mean level
    gain[:, 0] = np.where(low, contrast, gain[:, 0])
    gain[:, 1] = np.where(low, level - 0.5 * contrast, gain[:, 1])
    return replace(scene, gain=gain, period=period if periodic.any() else scene.period)


def _concat(scene: Scene, origin, axis_u, axis_v, extent, texture, density, offset, gain,
            period=None) -> Scene:
    """``scene`` with the given faces appended (``period``: theirs, default untiled)."""
    if scene.period is not None:
        added = np.zeros(len(origin)) if period is None else period
        period = np.concatenate([scene.period, added])
    return Scene(np.concatenate([scene.origin, origin]), np.concatenate([scene.axis_u, axis_u]),
                 np.concatenate([scene.axis_v, axis_v]), np.concatenate([scene.extent, extent]),
                 np.concatenate([scene.texture, texture]),
                 np.concatenate([scene.density, density]),
                 np.concatenate([scene.offset, offset]), np.concatenate([scene.gain, gain]),
                 period)


def add_box_copies(scene: Scene, hardness: Hardness, rng: np.random.Generator) -> Scene:
    """The scene with identical copies of its first box (faces ``ROOM_PLANES`` to
    ``ROOM_PLANES + 5``), each moved along the floor by one to two box widths and kept
    inside the room; a copy that would leave the room is dropped."""
    count = int(rng.integers(hardness.box_copies[0], hardness.box_copies[1] + 1))
    box = slice(ROOM_PLANES, ROOM_PLANES + 5)
    if count == 0 or len(scene) < ROOM_PLANES + 5:
        return scene
    x_lo, z_lo = scene.origin[0, 0], scene.origin[0, 2]
    x_hi, z_hi = x_lo + scene.extent[0, 0], z_lo + scene.extent[0, 1]
    top = ROOM_PLANES  # the box's top face spans its footprint
    u, v = scene.extent[top, 0] * scene.axis_u[top], scene.extent[top, 1] * scene.axis_v[top]
    footprint = scene.origin[top] + np.array([0 * u, u, v, u + v])  # (4, 3) corners
    width = float(scene.extent[top].max())
    for _ in range(count):
        angle = rng.uniform(-np.pi, np.pi)
        shift = rng.uniform(1.2, 2.0) * width * np.array([np.cos(angle), 0.0, np.sin(angle)])
        moved = footprint + shift
        if moved[:, 0].min() < x_lo + 0.1 or moved[:, 0].max() > x_hi - 0.1 \
                or moved[:, 2].min() < z_lo + 0.1 or moved[:, 2].max() > z_hi - 0.1:
            continue
        scene = _concat(scene, scene.origin[box] + shift, scene.axis_u[box], scene.axis_v[box],
                        scene.extent[box], scene.texture[box], scene.density[box],
                        scene.offset[box], scene.gain[box],
                        None if scene.period is None else scene.period[box])
    return scene


def add_occluders(scene: Scene, poses: Sequence[np.ndarray], Ks: Sequence[np.ndarray],
                  image_size: Sequence[int], hardness: Hardness, rng: np.random.Generator,
                  textures: Sequence[int]) -> Scene:
    """The scene with vertical textured panels 0.5-1.5 m in front of a random camera of
    ``poses`` (world-to-camera), inside its field of view, at least 0.5 m from every
    camera centre."""
    count = int(rng.integers(hardness.occluders[0], hardness.occluders[1] + 1))
    h, w = int(image_size[0]), int(image_size[1])
    centres = [-T[:3, :3].T @ T[:3, 3] for T in poses]
    added = []
    for _ in range(count):
        view = int(rng.integers(len(poses)))
        T, K = poses[view], Ks[view]
        pixel = np.array([rng.uniform(0, w - 1), rng.uniform(0, h - 1), 1.0])
        ray = T[:3, :3].T @ (np.linalg.inv(K) @ pixel)
        centre = centres[view] + rng.uniform(0.5, 1.5) * ray / ray[2]
        if min(np.linalg.norm(centre - c) for c in centres) < 0.5:
            continue
        facing = centres[view] - centre
        u = np.cross([0.0, 1.0, 0.0], facing)
        u /= max(np.linalg.norm(u), 1e-9)
        size = np.array([rng.uniform(0.08, 0.4), rng.uniform(0.3, 1.2)])
        origin = centre - 0.5 * size[0] * u - 0.5 * size[1] * np.array([0.0, 1.0, 0.0])
        added.append((origin, u, np.array([0.0, 1.0, 0.0]), size))
    if not added:
        return scene
    k = len(added)
    allowed = np.asarray(textures)
    return _concat(scene, np.array([a[0] for a in added]), np.array([a[1] for a in added]),
                   np.array([a[2] for a in added]), np.array([a[3] for a in added]),
                   allowed[rng.integers(0, len(allowed), k)], rng.uniform(70.0, 160.0, k),
                   rng.uniform(0.0, 512.0, (k, 2)),
                   np.stack([rng.uniform(0.55, 1.0, k), rng.uniform(0.0, 0.2, k)], 1))


def sample_light(scene: Scene, hardness: Hardness, rng: np.random.Generator
                 ) -> tuple[np.ndarray, np.ndarray] | None:
    """World positions (3,) of the point light at the two exposures, ``light_move`` apart,
    both inside the room; None when ``light_move`` is 0."""
    if hardness.light_move <= 0:
        return None
    x_lo, y_floor, z_lo = scene.origin[0]
    lo = np.array([x_lo, scene.origin[1, 1], z_lo]) + 0.2
    hi = np.array([x_lo + scene.extent[0, 0], y_floor, z_lo + scene.extent[0, 1]]) - 0.2
    first = rng.uniform(lo, hi)
    step = rng.normal(size=3)
    second = np.clip(first + hardness.light_move * step / np.linalg.norm(step), lo, hi)
    return first, second


def _motion_kernel(length: float, angle: float) -> np.ndarray:
    size = int(np.ceil(length)) | 1
    kernel = np.zeros((size, size), np.float32)
    c = size // 2
    d = 0.5 * length * np.array([np.cos(angle), np.sin(angle)])
    cv2.line(kernel, (int(round(c - d[0])), int(round(c - d[1]))),
             (int(round(c + d[0])), int(round(c + d[1]))), 1.0, 1, cv2.LINE_AA)
    return kernel / kernel.sum()


def degrade(image: np.ndarray, hardness: Hardness, rng: np.random.Generator) -> np.ndarray:
    """One view's photometric effects, in the order a camera applies them: gain and gamma,
    vignetting, motion then Gaussian blur, noise, JPEG.

    Args:
        image: (H, W) float32 in [0, 1].

    Returns:
        (H, W) float32 in [0, 1]; the input itself when every effect is neutral.
    """
    h, w = image.shape
    out = image.astype(np.float32)
    gain, gamma = _uniform(rng, hardness.gain), _uniform(rng, hardness.gamma)
    if gain != 1.0 or gamma != 1.0:
        out = np.clip(gain * out, 0.0, 1.0) ** np.float32(gamma)
    k = _uniform(rng, hardness.vignetting)
    if k > 0:
        ys, xs = np.mgrid[0:h, 0:w]
        r2 = ((xs - (w - 1) / 2) ** 2 + (ys - (h - 1) / 2) ** 2) / (((w - 1) / 2) ** 2
                                                                   + ((h - 1) / 2) ** 2)
        out = out * (1.0 - k * r2).astype(np.float32)
    length = _uniform(rng, hardness.motion_blur_px)
    if length >= 1.0:
        out = cv2.filter2D(out, -1, _motion_kernel(length, rng.uniform(0, np.pi)),
                           borderType=cv2.BORDER_REFLECT_101)
    sigma = _uniform(rng, hardness.blur_sigma)
    if sigma > 0:
        out = cv2.GaussianBlur(out, (0, 0), sigma)
    std = _uniform(rng, hardness.noise_std)
    if std > 0:
        out = out + rng.normal(0.0, std, out.shape).astype(np.float32)
    out = np.clip(out, 0.0, 1.0)
    if hardness.jpeg_quality is not None:
        quality = int(round(_uniform(rng, hardness.jpeg_quality)))
        ok, data = cv2.imencode(".jpg", (out * 255).round().astype(np.uint8),
                                [cv2.IMWRITE_JPEG_QUALITY, quality])
        if not ok:
            raise RuntimeError("degrade: JPEG encoding failed")
        out = cv2.imdecode(data, cv2.IMREAD_GRAYSCALE).astype(np.float32) / 255.0
    return out.astype(np.float32)
