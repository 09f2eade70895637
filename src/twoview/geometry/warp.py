"""Warp pixels from one view into another through a depth map, with a depth-consistency check.

Conventions: pixel centres at integer coordinates (``x`` = column, ``y`` = row); a point's
depth is read at its nearest pixel (``torch.round``); camera frame z forward;
``X1 = R X0 + t`` with ``T_0to1 = [[R, t], [0, 1]]``. A depth of 0 marks an invalid pixel.

:func:`warp_points` is the projection itself (pixels with their depths in camera 0 to
pixels and depths in camera 1); :func:`warp_with_depth` reads the depths from depth maps
and adds the validity checks.

Example:
    >>> x1, valid = warp_with_depth(x0, depth0, depth1, K0, K1, T_0to1)
    >>> x1.shape, valid.shape
    (torch.Size([B, N, 2]), torch.Size([B, N]))
"""

from __future__ import annotations

import torch
from torch import Tensor

from twoview.geometry.linalg import _check_shapes

__all__ = ["warp_points", "warp_with_depth"]


def _check_float_args(*items: tuple[str, Tensor]) -> None:
    """ValueError on a non-floating tensor (the module contract is float32 / float64)."""
    for name, x in items:
        if not x.is_floating_point():
            raise ValueError(f"{name}: expected a floating-point tensor, got {x.dtype}")


def _depth_at_nearest(depth: Tensor, xy: Tensor) -> tuple[Tensor, Tensor]:
    """Depth of the nearest pixel of each point, and whether that pixel lies in the image.

    Args:
        depth: (B, H, W) depth maps.
        xy: (B, N, 2) pixel coordinates (x, y).

    Returns:
        (B, N) depth (0 where the nearest pixel is outside the image) and (B, N) bool inside.
    """
    b, h, w = depth.shape
    cols, rows = xy[..., 0].round(), xy[..., 1].round()
    inside = (cols >= 0) & (cols <= w - 1) & (rows >= 0) & (rows <= h - 1)
    # non-finite coordinates would make the integer index undefined: park them at pixel 0
    flat = torch.where(inside, rows * w + cols, torch.zeros_like(cols)).long()
    d = torch.gather(depth.reshape(b, h * w), 1, flat)
    return torch.where(inside, d, torch.zeros_like(d)), inside


def warp_points(x0: Tensor, z0: Tensor, K0: Tensor, K1: Tensor, T_0to1: Tensor
                ) -> tuple[Tensor, Tensor]:
    """Pixels of image 0 at known depths, projected into image 1 (float64 math).

    ``X0 = z0 * K0^-1 [x0, 1]``, ``X1 = R X0 + t``, ``x1 = pi(K1 X1)``.

    Args:
        x0: (B, N, 2) pixel coordinates (x, y) in image 0.
        z0: (B, N) depths in camera 0.
        K0, K1: (B, 3, 3) intrinsics.
        T_0to1: (B, 4, 4) relative pose.

    Returns:
        x1: (B, N, 2) float64 pixels in image 1; finite wherever the inputs are (a point
        with ``z1 <= 0`` gets a meaningless projection instead of inf / NaN).
        z1: (B, N) float64 depths in camera 1 (the caller decides what ``z1 <= 0`` means).

    Raises:
        ValueError: on mismatched shapes or non-floating inputs.
    """
    _check_shapes(("x0", x0, ("B", "N", 2)), ("z0", z0, ("B", "N")), ("K0", K0, ("B", 3, 3)),
                  ("K1", K1, ("B", 3, 3)), ("T_0to1", T_0to1, ("B", 4, 4)))
    _check_float_args(("x0", x0), ("z0", z0), ("K0", K0), ("K1", K1), ("T_0to1", T_0to1))
    f64 = torch.float64
    x = x0.to(f64)
    hom = torch.cat([x, torch.ones_like(x[..., :1])], dim=-1)
    X0 = (hom @ torch.linalg.inv(K0.to(f64)).mT) * z0.to(f64)[..., None]
    T = T_0to1.to(f64)
    X1 = X0 @ T[:, :3, :3].mT + T[:, None, :3, 3]
    z1 = X1[..., 2]
    p = X1 @ K1.to(f64).mT
    x1 = p[..., :2] / torch.where(z1 > 0, p[..., 2], torch.ones_like(z1))[..., None]
    return x1, z1


def warp_with_depth(
    x0: Tensor,
    depth0: Tensor,
    depth1: Tensor,
    K0: Tensor,
    K1: Tensor,
    T_0to1: Tensor,
    depth_tol: float = 0.2,
) -> tuple[Tensor, Tensor]:
    """Warp pixels of image 0 into image 1 through depth0; check them against depth1.

    :func:`warp_points` of ``x0`` at ``depth0[round(x0)]``. A warped point is valid when
    depth0 > 0 at the nearest pixel of ``x0`` (inside image 0),
    ``z1 > 0``, the nearest pixel of ``x1`` lies in image 1 (``x1`` within half a pixel of
    the pixel-centre grid, i.e. inside the image area), and depth1 there is consistent with
    ``z1``: ``depth1 > 0`` and ``|depth1 - z1| / z1 < depth_tol`` (LoFTR's relative check,
    which rejects occluded points). The math runs in float64.

    Args:
        x0: (B, N, 2) pixel coordinates (x, y) in image 0, float32 or float64.
        depth0: (B, H0, W0) depth of image 0 (z in camera 0; 0 = invalid).
        depth1: (B, H1, W1) depth of image 1 (0 = invalid).
        K0: (B, 3, 3) intrinsics of camera 0.
        K1: (B, 3, 3) intrinsics of camera 1.
        T_0to1: (B, 4, 4) relative pose, ``X1 = R X0 + t``.
        depth_tol: relative depth tolerance of the consistency check (> 0).

    Returns:
        x1: (B, N, 2) warped pixels in image 1, dtype of ``x0``; finite wherever ``x0`` is,
        but meaningless where not valid.
        valid: (B, N) bool.

    Raises:
        ValueError: on mismatched shapes, non-floating inputs or ``depth_tol <= 0``.
    """
    _check_shapes(("x0", x0, ("B", "N", 2)), ("depth0", depth0, ("B", "H0", "W0")),
                  ("depth1", depth1, ("B", "H1", "W1")), ("K0", K0, ("B", 3, 3)),
                  ("K1", K1, ("B", 3, 3)), ("T_0to1", T_0to1, ("B", 4, 4)))
    _check_float_args(("x0", x0), ("depth0", depth0), ("depth1", depth1), ("K0", K0),
                      ("K1", K1), ("T_0to1", T_0to1))
    if not float(depth_tol) > 0:
        raise ValueError(f"depth_tol must be > 0, got {depth_tol}")
    f64 = torch.float64
    z0, _ = _depth_at_nearest(depth0.to(f64), x0.to(f64))
    x1, z1 = warp_points(x0, z0, K0, K1, T_0to1)
    ahead = z1 > 0
    d1, inside1 = _depth_at_nearest(depth1.to(f64), x1)
    z1_safe = torch.where(ahead, z1, torch.ones_like(z1))
    consistent = (d1 > 0) & ((d1 - z1).abs() < float(depth_tol) * z1_safe)
    valid = (z0 > 0) & ahead & inside1 & consistent
    return x1.to(x0.dtype), valid
