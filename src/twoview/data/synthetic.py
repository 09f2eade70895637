"""Synthetic two-view pairs with controlled outliers: the embedded default dataset.

Each pair is generated on the fly, deterministically from ``(seed, index, split)``, so every
DDP rank, worker and run sees the same pair. Conventions: ``x ~ K X``; ``T_0to1`` maps camera-0
coordinates to camera-1 coordinates, ``X1 = R X0 + t``; ``x1^T F x0 = 0`` with
``F = K1^-T [t]x R K0^-1``; pixel coordinates ``(u, v)`` in ``[0, W) x [0, H)``.

Example:
    >>> ds = SyntheticTwoView("hard", num_matches=(128, 256))
    >>> item = ds[42]
    >>> item["pair_id"]
    'synthetic_hard/000042'
"""

from __future__ import annotations

import dataclasses
import math
from typing import Any

import numpy as np
import torch
from torch.utils.data import Dataset

from twoview.data.synthetic_config import (
    SPLIT_CODES,
    SPLITS,
    SyntheticConfig,
    resolve_split,
)
from twoview.data.synthetic_outliers import (
    INLIER,
    OUTLIER_EPIPOLAR,
    OUTLIER_OBJECT,
    OUTLIER_REPEATED,
    OUTLIER_UNIFORM,
    SYNTHETIC_TAU_SCHEMA,
    epipolar_outliers,
    moving_object_matches,
    repeated_texture_outliers,
    side_features,
    uniform_outliers,
)
from twoview.data.synthetic_scene import (
    add_noise,
    fundamental_from_pose,
    inside_image,
    project,
    sample_intrinsics,
    sample_pose,
    sample_structure,
    scene_candidates,
    skew,
    visible_points,
)
from twoview.errors import UsageError

__all__ = [
    "SPLITS",
    "SPLIT_CODES",
    "SyntheticConfig",
    "SyntheticTwoView",
    "generate_pair",
    "resolve_split",
]

def _split_outlier_counts(
    rng: np.random.Generator, n_out: int, n_in: int, cfg: SyntheticConfig
) -> np.ndarray:
    """Counts of the outlier codes 1..4, structured groups capped relative to the inliers."""
    counts = np.zeros(4, dtype=np.int64)
    if n_out == 0:
        return counts
    weights = np.asarray(cfg.outlier_weights, dtype=float)
    counts[:] = rng.multinomial(n_out, weights / weights.sum())
    cap = int(math.floor(cfg.max_structured_frac * n_in))
    for k in (OUTLIER_REPEATED - 1, OUTLIER_OBJECT - 1):
        excess = max(int(counts[k]) - cap, 0)
        counts[k] -= excess
        counts[0] += excess
    return counts


# --------------------------------------------------------------------------- one pair
def generate_pair(cfg: SyntheticConfig, seed: int, index: int, split_code: int) -> dict[str, Any]:
    """Generate one pair as numpy arrays (deterministic in ``(seed, index, split_code)``).

    Args:
        cfg: generation parameters.
        seed: dataset seed (non-negative).
        index: pair index (non-negative).
        split_code: split stream, see :data:`SPLIT_CODES`.

    Returns:
        dict with unpadded arrays: ``x0``, ``x1`` (N, 2) float64, ``tau`` (N, 4) float32,
        ``is_inlier`` (N,) bool, ``outlier_type`` (N,) int8, ``K0``, ``K1``, ``R`` (3, 3),
        ``t`` (3,), ``F_gt`` (3, 3, unit Frobenius norm, largest-magnitude entry positive),
        ``E_gt`` (3, 3, ``[t/|t|]x R``), ``x0_gt``, ``x1_gt`` (V, 2) noise-free, ``noise_px``
        and ``outlier_ratio`` (realised) floats.
    """
    rng = np.random.default_rng(np.random.SeedSequence([int(seed), int(index), int(split_code)]))
    h, w = cfg.image_size

    f0 = rng.uniform(*cfg.focal_px)
    f1 = float(np.clip(f0 * rng.uniform(*cfg.focal_ratio), *cfg.focal_px))
    K0 = sample_intrinsics(rng, cfg, f0)
    K1 = sample_intrinsics(rng, cfg, f1)
    k0_inv = np.linalg.inv(K0)
    sigma = float(rng.uniform(*cfg.noise_px))
    margin = 3.0 * sigma

    # Pose and structure, re-drawn until the views overlap reasonably.
    d_lo, d_hi = cfg.depth_range
    rate = 0.0
    for _ in range(20):
        centre_depth = rng.uniform(d_lo + 0.25 * (d_hi - d_lo), d_lo + 0.6 * (d_hi - d_lo))
        R, t = sample_pose(rng, cfg, centre_depth)
        structure = sample_structure(rng, cfg, k0_inv, centre_depth)
        X0, uv = scene_candidates(rng, 256, structure, k0_inv, cfg)
        X1 = X0 @ R.T + t
        front = X1[:, 2] > 0.2 * d_lo
        ok = inside_image(project(X1[front], K1), cfg.image_size, margin)
        ok &= inside_image(uv[front], cfg.image_size, margin)
        rate = ok.sum() / 256.0
        if rate >= 0.15:
            break
    F = fundamental_from_pose(R, t, K0, K1)

    # Match counts.
    n = int(rng.integers(cfg.num_matches[0], cfg.num_matches[1] + 1))
    lo, hi = cfg.outlier_ratio
    n_out = int(round(rng.uniform(lo, hi) * n))
    n_out = min(max(n_out, math.ceil(lo * n - 1e-9)), math.floor(hi * n + 1e-9), n)
    n_in = n - n_out
    counts = _split_outlier_counts(rng, n_out, n_in, cfg)

    obj = None
    if counts[OUTLIER_OBJECT - 1] > 0:
        obj = moving_object_matches(rng, int(counts[3]), K0, K1, R, t, F, sigma, cfg)
        if obj is None:
            counts[0] += counts[3]
            counts[3] = 0
    n_uni, n_epi, n_rep = int(counts[0]), int(counts[1]), int(counts[2])
    pool_rep = 3 * n_rep + 16 if n_rep > 0 else 0
    n_pool = n_in + n_uni + n_epi + pool_rep + cfg.num_gt
    _, xp0, xp1 = visible_points(rng, n_pool, structure, K0, K1, R, t, cfg, margin, rate)
    x0_gt, x1_gt = xp0[n_pool - cfg.num_gt :], xp1[n_pool - cfg.num_gt :]
    xp0_obs = add_noise(rng, xp0[: n_pool - cfg.num_gt], sigma, cfg.image_size)

    x0_parts, x1_parts, type_parts = [], [], []
    spare_x0 = np.zeros((0, 2))  # unused repeated-texture candidates
    s = 0
    # Inliers.
    x0_parts.append(xp0_obs[s : s + n_in])
    x1_parts.append(add_noise(rng, xp1[s : s + n_in], sigma, cfg.image_size))
    type_parts.append(np.full(n_in, INLIER))
    s += n_in
    # Repeated texture (failures become uniform).
    if n_rep > 0:
        idx, x1r = repeated_texture_outliers(
            rng, xp0_obs[s : s + pool_rep], xp1[s : s + pool_rep], n_rep, sigma, cfg
        )
        x0_parts.append(xp0_obs[s + idx])
        x1_parts.append(x1r)
        type_parts.append(np.full(idx.size, OUTLIER_REPEATED))
        unused = np.ones(pool_rep, dtype=bool)
        unused[idx] = False
        spare_x0 = xp0_obs[s : s + pool_rep][unused]
        s += pool_rep
        n_uni += n_rep - idx.size
    # Epipolar-line shifts (failures become uniform).
    if n_epi > 0:
        x0e = xp0_obs[s : s + n_epi]
        x1e, ok = epipolar_outliers(rng, x0e, xp1[s : s + n_epi], F, sigma, cfg)
        x1e[~ok] = uniform_outliers(rng, int((~ok).sum()), cfg.image_size)
        x0_parts.append(x0e)
        x1_parts.append(x1e)
        type_parts.append(np.where(ok, OUTLIER_EPIPOLAR, OUTLIER_UNIFORM))
        s += n_epi
    # Moving object.
    if obj is not None:
        x0_parts.append(obj[0])
        x1_parts.append(obj[1])
        type_parts.append(np.full(obj[0].shape[0], OUTLIER_OBJECT))
    # Uniform: x0 from real scene points (the pool, or the unused repeated-texture candidates).
    if n_uni > 0:
        x0u = np.concatenate([xp0_obs[s:], spare_x0])[:n_uni]
        x0_parts.append(x0u)
        x1_parts.append(uniform_outliers(rng, n_uni, cfg.image_size))
        type_parts.append(np.full(n_uni, OUTLIER_UNIFORM))

    types = np.concatenate(type_parts).astype(np.int8)
    perm = rng.permutation(types.size)
    x0 = np.concatenate(x0_parts)[perm]
    x1 = np.concatenate(x1_parts)[perm]
    types = types[perm]
    tau = side_features(rng, types, sigma, cfg)

    t_unit = t / np.linalg.norm(t)
    E = skew(t_unit) @ R
    F_gt = F / np.linalg.norm(F)
    F_gt *= np.sign(F_gt.flat[np.argmax(np.abs(F_gt))])
    return {
        "x0": x0,
        "x1": x1,
        "tau": tau,
        "is_inlier": types == INLIER,
        "outlier_type": types,
        "K0": K0,
        "K1": K1,
        "R": R,
        "t": t,
        "F_gt": F_gt,
        "E_gt": E,
        "x0_gt": x0_gt,
        "x1_gt": x1_gt,
        "noise_px": sigma,
        "outlier_ratio": float(np.count_nonzero(types)) / max(types.size, 1),
        "image_size": (h, w),
    }


# --------------------------------------------------------------------------- dataset
class SyntheticTwoView(Dataset):
    """Synthetic two-view pairs with labelled, mixed outliers, generated on the fly.

    Args:
        split: a key of :data:`SPLITS`, the ``synthetic_`` prefix optional (``"hard"``).
        seed: dataset seed; pair ``i`` is a pure function of ``(seed, i, split)``.
        num_pairs: dataset length; None keeps the preset.
        **overrides: any :class:`SyntheticConfig` field, e.g. ``num_matches=(128, 256)``.

    Raises:
        ValueError: unknown split, or invalid config values.
        TypeError: unknown override name.

    Each item (M = ``max_matches``, V = ``num_gt``; padded rows are zero, mask/is_inlier False):
        ``x0``, ``x1``: (M, 2) float32 pixels; ``tau``: (M, 4) float32
        ``[conf, d_2, d_cos, std]``; ``mask``: (M,) bool; ``is_inlier``: (M,) bool (labels:
        metrics/tests only); ``outlier_type``: (M,) int8 (0 inlier, 1 uniform, 2 epipolar,
        3 repeated texture, 4 moving object); ``K0``, ``K1``: (3, 3) float32; ``T_0to1``: (4, 4)
        float32; ``F_gt``: (3, 3) float32, unit Frobenius norm; ``E_gt``: (3, 3) float32,
        ``[t/|t|]x R``; ``x0_gt``, ``x1_gt``: (V, 2) float32 noise-free; ``noise_px``,
        ``outlier_ratio``: float; ``pair_id``: str ``"synthetic_<split>/<index:06d>"``;
        ``image_size``: (2,) int64 ``(H, W)``; ``tau_schema``: the tuple of tau channel
        names :data:`~twoview.data.synthetic_outliers.SYNTHETIC_TAU_SCHEMA`.
    """

    def __init__(
        self, split: str = "train", seed: int = 0, num_pairs: int | None = None, **overrides: Any
    ) -> None:
        super().__init__()
        self.split = resolve_split(split)
        if num_pairs is not None:
            overrides["num_pairs"] = num_pairs
        fields = {f.name for f in dataclasses.fields(SyntheticConfig)}
        unknown = sorted(set(overrides) - fields)
        if unknown:
            raise TypeError(f"unknown SyntheticConfig fields {unknown}; valid: {sorted(fields)}")
        self.config = dataclasses.replace(SPLITS[self.split], **overrides)
        if int(seed) < 0:
            raise UsageError(f"seed must be non-negative, got {seed}")
        self.seed = int(seed)
        self.max_matches = self.config.padded_length
        prefix = self.split if self.split.startswith("synthetic_") else f"synthetic_{self.split}"
        self._prefix = prefix

    def __len__(self) -> int:
        return self.config.num_pairs

    def generate(self, index: int) -> dict[str, Any]:
        """The unpadded numpy arrays of pair ``index`` (see :func:`generate_pair`)."""
        return generate_pair(self.config, self.seed, index, SPLIT_CODES[self.split])

    def __getitem__(self, index: int) -> dict[str, Any]:
        index = int(index)
        if not 0 <= index < len(self):
            raise IndexError(f"index {index} out of range for {len(self)} pairs")
        p = self.generate(index)
        n, m = p["x0"].shape[0], self.max_matches

        def pad(a: np.ndarray, dtype: Any) -> torch.Tensor:
            out = np.zeros((m, *a.shape[1:]), dtype=dtype)
            out[:n] = a
            return torch.from_numpy(out)

        T = np.eye(4)
        T[:3, :3], T[:3, 3] = p["R"], p["t"]
        f32 = np.float32
        return {
            "x0": pad(p["x0"], f32),
            "x1": pad(p["x1"], f32),
            "tau": pad(p["tau"], f32),
            "mask": pad(np.ones(n, dtype=bool), bool),
            "is_inlier": pad(p["is_inlier"], bool),
            "outlier_type": pad(p["outlier_type"], np.int8),
            "K0": torch.from_numpy(p["K0"].astype(f32)),
            "K1": torch.from_numpy(p["K1"].astype(f32)),
            "T_0to1": torch.from_numpy(T.astype(f32)),
            "F_gt": torch.from_numpy(p["F_gt"].astype(f32)),
            "E_gt": torch.from_numpy(p["E_gt"].astype(f32)),
            "x0_gt": torch.from_numpy(p["x0_gt"].astype(f32)),
            "x1_gt": torch.from_numpy(p["x1_gt"].astype(f32)),
            "noise_px": float(p["noise_px"]),
            "outlier_ratio": float(p["outlier_ratio"]),
            "pair_id": f"{self._prefix}/{index:06d}",
            "image_size": torch.tensor(p["image_size"], dtype=torch.int64),
            "tau_schema": SYNTHETIC_TAU_SCHEMA,
        }

    def __repr__(self) -> str:
        return (
            f"SyntheticTwoView(split={self.split!r}, seed={self.seed}, num_pairs={len(self)}, "
            f"max_matches={self.max_matches})"
        )
