"""Outlier models and side features (tau) for the synthetic two-view dataset.

Everything here is plain numpy on one pair and draws its randomness from an explicit
``numpy.random.Generator``; :mod:`twoview.data.synthetic` assembles the pieces.

Outlier codes (``outlier_type`` in a dataset item):

* ``0`` inlier: a noisy projection of a static scene point.
* ``1`` uniform: the second point is uniform over image 1.
* ``2`` epipolar: the second point is moved along the true epipolar line by a large offset.
  A fraction ``epipolar_on_line_frac`` stays on the line (residual at noise level: labelled
  an outlier, but harmless to F); the rest sit ``near_epipolar_px`` off the line (harmful).
* ``3`` repeated texture: one constant 2-D offset applied to a spatially compact group of true
  matches (a consistent wrong shift; it agrees with ``T_delta^-T F`` for the shift ``T_delta``).
* ``4`` moving object: true matches of a second object that moved rigidly between the views,
  hence consistent with a different fundamental matrix.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np

from twoview.data.synthetic_scene import (
    axis_angle_to_matrix,
    homogeneous,
    inside_image,
    project,
    sampson_distance,
    unit_vector,
)

if TYPE_CHECKING:  # pragma: no cover
    from twoview.data.synthetic_config import SyntheticConfig

INLIER = 0
OUTLIER_UNIFORM = 1
OUTLIER_EPIPOLAR = 2
OUTLIER_REPEATED = 3
OUTLIER_OBJECT = 4
OUTLIER_TYPE_NAMES: dict[int, str] = {
    INLIER: "inlier",
    OUTLIER_UNIFORM: "uniform",
    OUTLIER_EPIPOLAR: "epipolar",
    OUTLIER_REPEATED: "repeated_texture",
    OUTLIER_OBJECT: "moving_object",
}

SYNTHETIC_TAU_SCHEMA = ("synthetic.conf", "synthetic.d_2", "synthetic.d_cos", "synthetic.std")
"""Channel names of the synthetic side features (:func:`side_features`): the schema a head
trained on synthetic pairs expects, and the one a head without a recorded schema assumes."""

# Latent match quality per outlier code, in units of ``tau_separation`` (inlier = 1).
# Structured outliers are real-looking matches, so they sit close to the inliers.
_TAU_QUALITY = np.array([1.0, 0.0, 0.3, 0.55, 0.7])
# Loading of each tau channel's driving variable on the latent quality.
_TAU_LOADING = np.array([0.75, 0.7, 0.6])


def _random_signs(rng: np.random.Generator, n: int) -> np.ndarray:
    return rng.integers(0, 2, size=n) * 2.0 - 1.0


# --------------------------------------------------------------------------- outlier models
def uniform_outliers(rng: np.random.Generator, n: int, image_size: tuple[int, int]) -> np.ndarray:
    """Second-image points uniform over the image.

    Args:
        rng: random generator.
        n: number of points.
        image_size: (H, W).

    Returns:
        (n, 2) pixels.
    """
    h, w = image_size
    return rng.uniform((0.0, 0.0), (float(w), float(h)), size=(n, 2))


def epipolar_outliers(
    rng: np.random.Generator,
    x0: np.ndarray,
    x1_true: np.ndarray,
    F: np.ndarray,
    sigma: float,
    cfg: SyntheticConfig,
) -> tuple[np.ndarray, np.ndarray]:
    """Second points moved along the true epipolar line of ``x0`` (type 2).

    The true second point is projected onto the epipolar line ``F x0``, shifted along it by a
    random signed offset in ``cfg.epipolar_shift_px`` and then moved off the line: by pixel
    noise for the "on-line" fraction, by ``cfg.near_epipolar_px`` for the rest. When the
    shifted point leaves the image, the opposite sign and halved offsets are tried.

    Args:
        rng: random generator.
        x0: (n, 2) observed (noisy) first points.
        x1_true: (n, 2) noise-free true second points.
        F: (3, 3) ground-truth fundamental matrix (any scale).
        sigma: pixel noise of the pair.
        cfg: dataset config.

    Returns:
        ``(x1, ok)``: (n, 2) pixels and (n,) bool, False where no candidate stayed inside the
        image (the caller turns those into uniform outliers).
    """
    n = x0.shape[0]
    lines = homogeneous(x0) @ F.T
    lines = lines / np.maximum(np.hypot(lines[:, 0], lines[:, 1]), 1e-300)[:, None]
    normal = lines[:, :2]
    along = np.stack([-normal[:, 1], normal[:, 0]], axis=1)
    dist = np.sum(homogeneous(x1_true) * lines, axis=1)
    foot = x1_true - dist[:, None] * normal
    on_line = rng.random(n) < cfg.epipolar_on_line_frac
    off = np.where(
        on_line,
        rng.normal(0.0, max(sigma, 1e-12), size=n) if sigma > 0 else np.zeros(n),
        _random_signs(rng, n) * rng.uniform(*cfg.near_epipolar_px, size=n),
    )
    shift = _random_signs(rng, n) * rng.uniform(*cfg.epipolar_shift_px, size=n)
    scales = np.array([1.0, -1.0, 0.5, -0.5, 0.25, -0.25])
    cand = (
        foot[:, None, :]
        + (shift[:, None] * scales)[:, :, None] * along[:, None, :]
        + off[:, None, None] * normal[:, None, :]
    )
    ok = inside_image(cand.reshape(-1, 2), cfg.image_size).reshape(n, scales.size)
    first = np.argmax(ok, axis=1)
    return cand[np.arange(n), first], ok.any(axis=1)


def repeated_texture_outliers(
    rng: np.random.Generator,
    x0: np.ndarray,
    x1_true: np.ndarray,
    n: int,
    sigma: float,
    cfg: SyntheticConfig,
) -> tuple[np.ndarray, np.ndarray]:
    """A constant wrong 2-D shift applied to a spatially compact group of true matches (type 3).

    The group is the ``n`` pool points closest (in image 0) to a random anchor among those whose
    shifted second point stays inside image 1.

    Args:
        rng: random generator.
        x0: (M, 2) observed first points of the candidate pool.
        x1_true: (M, 2) noise-free second points of the pool.
        n: group size wanted.
        sigma: pixel noise of the pair.
        cfg: dataset config.

    Returns:
        ``(idx, x1)``: (k,) pool indices and (k, 2) shifted noisy second points, k <= n.
    """
    m = x0.shape[0]
    if n <= 0 or m == 0:
        return np.zeros(0, dtype=np.int64), np.zeros((0, 2))
    angle = rng.uniform(0.0, 2.0 * np.pi)
    delta = rng.uniform(*cfg.repeated_offset_px) * np.array([np.cos(angle), np.sin(angle)])
    x1 = x1_true + delta + rng.normal(0.0, 1.0, size=(m, 2)) * sigma
    ok = inside_image(x1, cfg.image_size)
    if not ok.any():
        return np.zeros(0, dtype=np.int64), np.zeros((0, 2))
    anchor = x0[rng.choice(np.flatnonzero(ok))]
    d2 = np.sum((x0 - anchor) ** 2, axis=1)
    d2[~ok] = np.inf
    idx = np.argsort(d2, kind="stable")[: min(n, int(ok.sum()))]
    return idx, x1[idx]


def moving_object_matches(
    rng: np.random.Generator,
    n: int,
    K0: np.ndarray,
    K1: np.ndarray,
    R: np.ndarray,
    t: np.ndarray,
    F: np.ndarray,
    sigma: float,
    cfg: SyntheticConfig,
    max_tries: int = 8,
) -> tuple[np.ndarray, np.ndarray] | None:
    """Matches on a second object that moves rigidly between the two views (type 4).

    A compact blob of 3-D points is placed in front of camera 0 and moved by its own rotation
    (about its centre) and translation before camera 1 sees it, so its matches obey
    ``F_obj = K1^-T [R (c - R_o c + t_o) + t]x (R R_o) K0^-1`` instead of F. A motion is only
    accepted when the clean matches are far from F (median Sampson distance at least
    ``cfg.object_min_epipolar_px``).

    Args:
        rng: random generator.
        n: number of matches.
        K0: (3, 3) intrinsics of camera 0.
        K1: (3, 3) intrinsics of camera 1.
        R: (3, 3) camera rotation, ``X1 = R X0 + t``.
        t: (3,) camera translation.
        F: (3, 3) ground-truth fundamental matrix (any scale).
        sigma: pixel noise of the pair.
        cfg: dataset config.
        max_tries: placements/motions tried before giving up.

    Returns:
        ``(x0, x1)`` noisy (n, 2) pixel arrays, or None when no valid object was found.
    """
    if n <= 0:
        return None
    h, w = cfg.image_size
    d_lo, d_hi = cfg.depth_range
    z_min = 0.2 * d_lo
    margin = 3.0 * sigma
    k0_inv = np.linalg.inv(K0)
    m = 3 * n + 32
    for _ in range(max_tries):
        uv = rng.uniform((0.2 * w, 0.2 * h), (0.8 * w, 0.8 * h))
        depth = rng.uniform(d_lo + 0.15 * (d_hi - d_lo), d_lo + 0.6 * (d_hi - d_lo))
        centre = k0_inv @ np.array([uv[0], uv[1], 1.0]) * depth
        radius = rng.uniform(*cfg.object_size) * depth
        pts = centre + radius * rng.uniform(-1.0, 1.0, size=(m, 3)) * np.array([1.0, 1.0, 0.7])
        rot = axis_angle_to_matrix(
            unit_vector(rng), np.radians(rng.uniform(*cfg.object_rotation_deg))
        )
        trans = unit_vector(rng) * rng.uniform(*cfg.object_translation) * depth
        pts1 = ((pts - centre) @ rot.T + centre + trans) @ R.T + t
        ok = (pts[:, 2] > z_min) & (pts1[:, 2] > z_min)
        x0c = project(pts, K0)
        x1c = project(np.where(ok[:, None], pts1, 1.0), K1)
        ok &= inside_image(x0c, cfg.image_size, margin) & inside_image(x1c, cfg.image_size, margin)
        sel = np.flatnonzero(ok)[:n]
        if sel.size < n:
            continue
        x0c, x1c = x0c[sel], x1c[sel]
        if np.median(sampson_distance(F, x0c, x1c)) < cfg.object_min_epipolar_px:
            continue
        noise = rng.normal(0.0, 1.0, size=(2, n, 2)) * sigma
        x0o = np.clip(x0c + noise[0], 0.0, np.nextafter(np.array([w, h], float), 0.0))
        x1o = np.clip(x1c + noise[1], 0.0, np.nextafter(np.array([w, h], float), 0.0))
        return x0o, x1o
    return None


# --------------------------------------------------------------------------- side features
def side_features(
    rng: np.random.Generator, types: np.ndarray, sigma: float, cfg: SyntheticConfig
) -> np.ndarray:
    """LoFTR-like side information ``tau`` for each match.

    Each match has a latent quality ``q = s * Q[type] - 0.15 s sigma [inlier] + g + e`` with
    ``s = cfg.tau_separation``, ``Q = (1, 0, 0.3, 0.55, 0.7)`` for the codes 0..4, a pair-level
    offset ``g ~ N(0, 0.35^2)`` and ``e ~ N(0, 1)``. Three channel drivers
    ``u_k = l_k q + sqrt(1 - l_k^2) n_k`` (``l = 0.75, 0.7, 0.6``, ``n_k ~ N(0, 1)``) give

    * ``conf = 0.2 + 0.8 sigmoid(1.3 u_0 - 0.4)`` in (0.2, 1) (LoFTR's coarse threshold is 0.2);
    * a descriptor cosine similarity ``c = tanh(0.8 + 0.5 u_1)`` and descriptor norms
      ``a, b ~ logN(0, 0.2^2)``; ``d_cos = 1 - c`` and ``d_2 = sqrt(a^2 + b^2 - 2 a b c)``
      (so the two distances are correlated but not functions of each other);
    * ``std = 0.04 + 0.9 sigmoid(-0.9 u_2 - 1 + 0.35 sigma)``: the fine-level position spread
      in window units, larger for noisier pairs.

    Every channel is a continuous function of Gaussian noise, so inlier and outlier values
    overlap everywhere (no channel determines the label).

    Args:
        rng: random generator.
        types: (N,) outlier codes (0 = inlier).
        sigma: pixel noise of the pair.
        cfg: dataset config (``tau_separation``).

    Returns:
        (N, 4) float32 ``[conf, d_2, d_cos, std]``.
    """
    n = types.shape[0]
    s = cfg.tau_separation
    quality = s * _TAU_QUALITY[types] - 0.15 * s * sigma * (types == INLIER)
    quality = quality + rng.normal(0.0, 0.35) + rng.normal(size=n)
    lam = _TAU_LOADING
    u = lam * quality[:, None] + np.sqrt(1.0 - lam**2) * rng.normal(size=(n, 3))
    conf = 0.2 + 0.8 / (1.0 + np.exp(-(1.3 * u[:, 0] - 0.4)))
    cos_sim = np.tanh(0.8 + 0.5 * u[:, 1])
    norms = np.exp(rng.normal(0.0, 0.2, size=(n, 2)))
    a, b = norms[:, 0], norms[:, 1]
    d2 = np.sqrt(np.maximum(a * a + b * b - 2.0 * a * b * cos_sim, 0.0))
    std = 0.04 + 0.9 / (1.0 + np.exp(0.9 * u[:, 2] + 1.0 - 0.35 * sigma))
    return np.stack([conf, d2, 1.0 - cos_sim, std], axis=1).astype(np.float32)
