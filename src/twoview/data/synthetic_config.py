"""Split presets of the synthetic two-view dataset: ``SyntheticConfig`` and ``SPLITS``."""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass

from twoview.errors import UsageError

__all__ = ["SPLITS", "SPLIT_CODES", "SyntheticConfig", "resolve_split"]

_RANGE_FIELDS = (
    "num_matches",
    "outlier_ratio",
    "epipolar_shift_px",
    "near_epipolar_px",
    "repeated_offset_px",
    "object_size",
    "object_translation",
    "object_rotation_deg",
    "noise_px",
    "focal_px",
    "focal_ratio",
    "depth_range",
    "baseline",
)


@dataclass(frozen=True)
class SyntheticConfig:
    """Generation parameters of one split. Ranges ``(lo, hi)`` are sampled uniformly per pair.

    Attributes:
        num_pairs: dataset length (pairs are generated on the fly; this is an index range).
        num_matches: inclusive range of the number N of matches per pair.
        max_matches: padded length of the per-match arrays; None means ``num_matches[1]``.
        outlier_ratio: range of the outlier fraction per pair (realised as an integer count).
        outlier_weights: relative proportions of the outlier codes 1..4 (uniform, epipolar,
            repeated texture, moving object).
        max_structured_frac: cap on each structured group (codes 3 and 4) as a fraction of the
            inlier count, so the static scene stays the dominant consistent motion; the excess
            becomes uniform outliers.
        epipolar_on_line_frac: fraction of code-2 outliers left on the epipolar line.
        epipolar_shift_px: magnitude of the shift along the epipolar line.
        near_epipolar_px: distance off the line of the near-epipolar code-2 outliers.
        repeated_offset_px: magnitude of the repeated-texture shift (one per pair).
        object_size: moving-object half-extent relative to its depth.
        object_translation: moving-object translation relative to its depth.
        object_rotation_deg: moving-object rotation about its centre, degrees.
        object_min_epipolar_px: minimum median Sampson distance of the object under F_gt.
        noise_px: range of the per-pair Gaussian pixel noise sigma (both images).
        focal_px: range of the focal length of camera 0.
        focal_ratio: range of f1 / f0 (f1 is clipped to ``focal_px``).
        aspect_jitter: relative fy / fx jitter, ``fy = fx (1 + U(-j, j))``.
        principal_jitter: principal point offset from the centre, as a fraction of W and H.
        depth_range: scene depths in camera 0.
        baseline: range of ``|t|`` (scene units).
        max_rotation_deg: maximum relative rotation angle.
        num_gt: number V of noise-free virtual ground-truth correspondences.
        image_size: (H, W) of both images.
        tau_separation: inlier/outlier separation of the side features (larger = easier).
    """

    num_pairs: int = 2000
    num_matches: tuple[int, int] = (256, 2048)
    max_matches: int | None = None
    outlier_ratio: tuple[float, float] = (0.0, 0.8)
    outlier_weights: tuple[float, float, float, float] = (0.4, 0.2, 0.2, 0.2)
    max_structured_frac: float = 0.5
    epipolar_on_line_frac: float = 0.25
    epipolar_shift_px: tuple[float, float] = (40.0, 250.0)
    near_epipolar_px: tuple[float, float] = (5.0, 30.0)
    repeated_offset_px: tuple[float, float] = (20.0, 80.0)
    object_size: tuple[float, float] = (0.08, 0.2)
    object_translation: tuple[float, float] = (0.05, 0.2)
    object_rotation_deg: tuple[float, float] = (5.0, 20.0)
    object_min_epipolar_px: float = 8.0
    noise_px: tuple[float, float] = (0.2, 2.0)
    focal_px: tuple[float, float] = (400.0, 1200.0)
    focal_ratio: tuple[float, float] = (0.8, 1.25)
    aspect_jitter: float = 0.02
    principal_jitter: float = 0.03
    depth_range: tuple[float, float] = (2.0, 10.0)
    baseline: tuple[float, float] = (0.2, 1.5)
    max_rotation_deg: float = 30.0
    num_gt: int = 64
    image_size: tuple[int, int] = (480, 640)
    tau_separation: float = 2.5

    def __post_init__(self) -> None:
        # Accept lists (e.g. from Hydra/OmegaConf) for the tuple fields.
        for name in (*_RANGE_FIELDS, "outlier_weights", "image_size"):
            try:
                value = tuple(getattr(self, name))
            except TypeError as err:
                raise UsageError(
                    f"{name}: expected a sequence, got {getattr(self, name)!r}"
                ) from err
            if name in ("num_matches", "image_size"):
                value = tuple(int(v) for v in value)
            else:
                value = tuple(float(v) for v in value)
            if name in _RANGE_FIELDS and len(value) != 2:
                raise UsageError(f"{name}: expected (lo, hi), got {value}")
            object.__setattr__(self, name, value)
        for name in _RANGE_FIELDS:
            lo, hi = getattr(self, name)
            if not lo <= hi:
                raise UsageError(f"{name}: expected lo <= hi, got {(lo, hi)}")
        if self.num_matches[0] < 1:
            raise UsageError(f"num_matches must be >= 1, got {self.num_matches}")
        if not (0.0 <= self.outlier_ratio[0] and self.outlier_ratio[1] <= 1.0):
            raise UsageError(f"outlier_ratio must lie in [0, 1], got {self.outlier_ratio}")
        if self.noise_px[0] < 0:
            raise UsageError(f"noise_px must be >= 0, got {self.noise_px}")
        if len(self.outlier_weights) != 4 or min(self.outlier_weights) < 0:
            raise UsageError(f"outlier_weights: 4 non-negative values, got {self.outlier_weights}")
        if self.outlier_ratio[1] > 0 and sum(self.outlier_weights) <= 0:
            raise UsageError("outlier_weights must not all be zero when outliers are drawn")
        if self.max_matches is not None and self.max_matches < self.num_matches[1]:
            raise UsageError(
                f"max_matches={self.max_matches} < num_matches upper bound {self.num_matches[1]}"
            )
        if self.num_pairs < 0 or self.num_gt < 1 or len(self.image_size) != 2:
            raise UsageError("num_pairs >= 0, num_gt >= 1 and image_size = (H, W) required")
        if self.depth_range[0] <= 0 or self.focal_px[0] <= 0:
            raise UsageError("depth_range and focal_px must be positive")

    @property
    def padded_length(self) -> int:
        """Length M of the padded per-match arrays."""
        return int(self.max_matches if self.max_matches is not None else self.num_matches[1])


_BASE = SyntheticConfig()

SPLITS: dict[str, SyntheticConfig] = {
    "train": _BASE,
    "val": dataclasses.replace(_BASE, num_pairs=200),
    "synthetic_easy": dataclasses.replace(
        _BASE, num_pairs=500, outlier_ratio=(0.0, 0.3), outlier_weights=(0.7, 0.3, 0.0, 0.0)
    ),
    "synthetic_hard": dataclasses.replace(
        _BASE, num_pairs=500, outlier_ratio=(0.5, 0.8), outlier_weights=(0.35, 0.2, 0.2, 0.25)
    ),
    "synthetic_extreme": dataclasses.replace(
        _BASE, num_pairs=500, outlier_ratio=(0.85, 0.9), outlier_weights=(0.6, 0.2, 0.1, 0.1)
    ),
}
"""Fixed split presets (keys are the canonical split names)."""

SPLIT_CODES: dict[str, int] = {
    "train": 0,
    "val": 1,
    "synthetic_easy": 2,
    "synthetic_hard": 3,
    "synthetic_extreme": 4,
}
"""Third entry of each pair's ``SeedSequence``: one independent stream per split."""


def resolve_split(split: str) -> str:
    """Canonical split name; the ``synthetic_`` prefix is optional (``"hard"``).

    Raises:
        ValueError: for an unknown split, listing the valid ones.
    """
    name = str(split).strip().lower()
    short = name.removeprefix("synthetic_")
    for cand in (name, short, f"synthetic_{short}"):
        if cand in SPLITS:
            return cand
    valid = ", ".join(f"{k!r}" for k in SPLITS)
    raise UsageError(
        f"unknown synthetic split {split!r}; valid: {valid} (the 'synthetic_' prefix is optional)"
    )
