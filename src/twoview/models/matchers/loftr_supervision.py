"""Ground-truth supervision of LoFTR from depth: coarse cell matches and fine offsets.

Coarse level (:func:`coarse_supervision`): the coarse cell ``(col, row)`` of an image sits on
pixel ``(stride * col, stride * row)`` (kornia's convention, a grid of
``ceil(H / stride) x ceil(W / stride)`` cells for any image size). Every cell of each image
is warped into the other one through its depth with
:func:`twoview.geometry.warp_with_depth`, rounded to the nearest cell there, and the mutual
nearest neighbours (cell i -> j and j -> i, valid both ways, inside the masks) are the ground
truth. Unlike LoFTR's and kornia's supervision, the warp includes the depth-consistency
check, so occluded cells never become ground truth.

Fine level (:func:`fine_supervision`): the offset, in normalised fine-window units, from the
centre of cell j of image 1 to the warped centre of cell i of image 0.

Example:
    >>> spv = coarse_supervision(batch)
    >>> spv["conf_gt"].shape, spv["num_gt"]
    (torch.Size([B, L0, L1]), tensor([n0, n1]))
    >>> expec_f_gt = fine_supervision(spv, b_ids, i_ids, j_ids)
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import Any

import torch
from torch import Tensor

from twoview.geometry import warp_with_depth

__all__ = ["INVALID_WARP_PX", "coarse_supervision", "fine_supervision"]

INVALID_WARP_PX = -1.0e5
"""Pixel coordinate given to the cells of image 0 whose warp is invalid in ``w_pt0_i``: far
outside any fine window, so the fine loss's correctness filter drops them."""

_REQUIRED = ("image0", "image1", "depth0", "depth1", "K0", "K1", "T_0to1")


def check_tensor_shape(name: str, x: Any, shape: Sequence[int | None]) -> Tensor:
    """ValueError unless ``x`` is a tensor of ``shape`` (None: any size)."""
    if not isinstance(x, Tensor):
        raise ValueError(f"{name}: expected a torch.Tensor, got {type(x).__name__}")
    if x.ndim != len(shape) or any(s is not None and d != s for d, s in zip(x.shape, shape)):
        want = ", ".join("*" if s is None else str(s) for s in shape)
        raise ValueError(f"{name}: expected shape ({want}), got {tuple(x.shape)}")
    return x


def _cell_centres(batch_size: int, hw_c: tuple[int, int], stride: int, dtype: torch.dtype,
                 device: torch.device | str | None = None) -> Tensor:
    """Pixel positions of the coarse cells, row-major.

    Args:
        batch_size: B.
        hw_c: (h, w) coarse grid size.
        stride: pixels per coarse cell.

    Returns:
        (B, h * w, 2) pixel coordinates ``(stride * col, stride * row)``.
    """
    h, w = hw_c
    rows, cols = torch.meshgrid(torch.arange(h, device=device), torch.arange(w, device=device),
                                indexing="ij")
    xy = torch.stack([cols, rows], dim=-1).reshape(1, h * w, 2).to(dtype) * stride
    return xy.expand(batch_size, h * w, 2)


def _nearest_cell(x: Tensor, valid: Tensor, stride: int, hw_c: tuple[int, int]) -> Tensor:
    """(B, N) row-major index of the cell nearest to each (B, N, 2) pixel; -1 when invalid."""
    h, w = hw_c
    c = (x / stride).round()
    on_grid = (c[..., 0] >= 0) & (c[..., 0] <= w - 1) & (c[..., 1] >= 0) & (c[..., 1] <= h - 1)
    keep = valid & on_grid
    idx = torch.where(keep, c[..., 1] * w + c[..., 0], torch.zeros_like(c[..., 0])).long()
    return torch.where(keep, idx, torch.full_like(idx, -1))


def _coarse_mask(mask: Any, name: str, b: int, hw: tuple[int, int], stride: int) -> Tensor:
    """(B, L) bool: the pixel mask read at each cell's pixel, as kornia's LoFTR does."""
    m = check_tensor_shape(name, mask, (b, hw[0], hw[1]))
    return (m[:, ::stride, ::stride] != 0).flatten(1)


@torch.no_grad()
def coarse_supervision(batch: Mapping[str, Any], stride: int = 8,
                       depth_tol: float = 0.2) -> dict[str, Any]:
    """Ground-truth coarse matches of a batch of image pairs with depth (module docstring).

    Args:
        batch: mapping with ``image0`` (B, 1, H0, W0), ``image1`` (B, 1, H1, W1), ``depth0``
            (B, H0, W0), ``depth1`` (B, H1, W1) (0 = invalid), ``K0``, ``K1`` (B, 3, 3),
            ``T_0to1`` (B, 4, 4), optionally ``T_1to0`` (B, 4, 4) (else the inverse of
            ``T_0to1``) and ``mask0`` (B, H0, W0), ``mask1`` (B, H1, W1) bool valid pixels.
        stride: pixels per coarse cell (8 for LoFTR).
        depth_tol: relative depth-consistency tolerance of the warp.

    Returns:
        dict with
        ``conf_gt``: (B, L0, L1) bool, True on the ground-truth matches (L = h * w cells);
        ``spv_b_ids``, ``spv_i_ids``, ``spv_j_ids``: (K,) int64 the same matches, row-major
        in (b, i); a single dummy ``(0, 0, 0)`` when there is none (for kornia's padding);
        ``w_pt0_i``: (B, L0, 2) cell centres of image 0 warped into image 1 (pixels;
        :data:`INVALID_WARP_PX` where the warp is invalid);
        ``pt1_i``: (B, L1, 2) cell-centre pixels of image 1;
        ``hw0_c``, ``hw1_c``: (h, w) int grid sizes; ``num_gt``: (B,) int64 matches per pair;
        with masks also ``mask0_c`` (B, L0) and ``mask1_c`` (B, L1) bool valid cells.
        Floats have the dtype of ``K0`` (float32 for non-floating ``K0``).

    Raises:
        ValueError: on a missing key, a shape mismatch or a bad ``stride``.
    """
    missing = [k for k in _REQUIRED if k not in batch]
    if missing:
        raise ValueError(f"coarse_supervision: batch lacks {missing}")
    if int(stride) < 1:
        raise ValueError(f"stride must be >= 1, got {stride}")
    stride = int(stride)
    im0 = check_tensor_shape("image0", batch["image0"], (None, 1, None, None))
    b, _, h0, w0 = im0.shape
    _, _, h1, w1 = check_tensor_shape("image1", batch["image1"], (b, 1, None, None)).shape
    depth0 = check_tensor_shape("depth0", batch["depth0"], (b, h0, w0))
    depth1 = check_tensor_shape("depth1", batch["depth1"], (b, h1, w1))
    K0 = check_tensor_shape("K0", batch["K0"], (b, 3, 3))
    K1 = check_tensor_shape("K1", batch["K1"], (b, 3, 3))
    T01 = check_tensor_shape("T_0to1", batch["T_0to1"], (b, 4, 4))
    if batch.get("T_1to0") is not None:
        T10 = check_tensor_shape("T_1to0", batch["T_1to0"], (b, 4, 4))
    else:
        T10 = torch.linalg.inv(T01.to(torch.float64))
    dtype = K0.dtype if K0.is_floating_point() else torch.float32
    dev = depth0.device
    K0, K1, T01, T10 = (m.to(dev, dtype) for m in (K0, K1, T01, T10))
    depth0, depth1 = depth0.to(dtype), depth1.to(dev, dtype)
    hw0_c = (-(-h0 // stride), -(-w0 // stride))
    hw1_c = (-(-h1 // stride), -(-w1 // stride))
    l0, l1 = hw0_c[0] * hw0_c[1], hw1_c[0] * hw1_c[1]

    pt0_i = _cell_centres(b, hw0_c, stride, dtype, dev)
    pt1_i = _cell_centres(b, hw1_c, stride, dtype, dev)
    w_pt0_i, valid0 = warp_with_depth(pt0_i, depth0, depth1, K0, K1, T01, depth_tol)
    w_pt1_i, valid1 = warp_with_depth(pt1_i, depth1, depth0, K1, K0, T10, depth_tol)
    out: dict[str, Any] = {}
    if batch.get("mask0") is not None or batch.get("mask1") is not None:
        ones0 = torch.ones(b, h0, w0, dtype=torch.bool, device=dev)
        ones1 = torch.ones(b, h1, w1, dtype=torch.bool, device=dev)
        m0 = batch.get("mask0")
        m1 = batch.get("mask1")
        mask0_c = _coarse_mask(ones0 if m0 is None else m0, "mask0", b, (h0, w0), stride)
        mask1_c = _coarse_mask(ones1 if m1 is None else m1, "mask1", b, (h1, w1), stride)
        mask0_c, mask1_c = mask0_c.to(dev), mask1_c.to(dev)
        valid0 &= mask0_c
        valid1 &= mask1_c
        out.update(mask0_c=mask0_c, mask1_c=mask1_c)

    nn1 = _nearest_cell(w_pt0_i, valid0, stride, hw1_c)  # (B, L0) cell of image 1 or -1
    nn0 = _nearest_cell(w_pt1_i, valid1, stride, hw0_c)  # (B, L1) cell of image 0 or -1
    back = torch.gather(nn0, 1, nn1.clamp(min=0))
    mutual = (nn1 >= 0) & (back == torch.arange(l0, device=dev))
    b_ids, i_ids = torch.nonzero(mutual, as_tuple=True)
    j_ids = nn1[b_ids, i_ids]
    conf_gt = torch.zeros(b, l0, l1, dtype=torch.bool, device=dev)
    conf_gt[b_ids, i_ids, j_ids] = True
    num_gt = mutual.sum(dim=1)
    if b_ids.numel() == 0:
        b_ids = i_ids = j_ids = torch.zeros(1, dtype=torch.int64, device=dev)

    invalid = torch.full_like(w_pt0_i, INVALID_WARP_PX)
    out.update(
        conf_gt=conf_gt, spv_b_ids=b_ids, spv_i_ids=i_ids, spv_j_ids=j_ids,
        w_pt0_i=torch.where(valid0[..., None], w_pt0_i, invalid), pt1_i=pt1_i.contiguous(),
        hw0_c=hw0_c, hw1_c=hw1_c, num_gt=num_gt,
    )
    return out


def fine_supervision(spv: Mapping[str, Any], b_ids: Tensor, i_ids: Tensor, j_ids: Tensor,
                     stride_f: int = 2, window: int = 5) -> Tensor:
    """Ground-truth fine offsets of coarse matches, in normalised window units.

    ``expec_f_gt = (w_pt0_i[b, i] - pt1_i[b, j]) / stride_f / (window // 2)``: the offset
    from cell j's pixel in image 1 to the warped pixel of cell i, in the [-1, 1] frame of the
    fine window. It may exceed 1 in magnitude (LoFTR's fine loss drops those entries).

    Args:
        spv: output of :func:`coarse_supervision` (``w_pt0_i`` (B, L0, 2), ``pt1_i`` (B, L1, 2)).
        b_ids, i_ids, j_ids: (M,) int64 coarse matches (pair, cell of image 0, cell of image 1).
        stride_f: pixels per fine cell (2 for LoFTR).
        window: fine window size (odd, >= 3; 5 for LoFTR).

    Returns:
        (M, 2) offsets ``(dx, dy)``, dtype of ``w_pt0_i``.

    Raises:
        ValueError: on mismatched id shapes or bad ``stride_f`` / ``window``.
    """
    w_pt0_i = check_tensor_shape("spv['w_pt0_i']", spv.get("w_pt0_i"), (None, None, 2))
    pt1_i = check_tensor_shape("spv['pt1_i']", spv.get("pt1_i"), (w_pt0_i.shape[0], None, 2))
    m = check_tensor_shape("b_ids", b_ids, (None,)).shape[0]
    check_tensor_shape("i_ids", i_ids, (m,))
    check_tensor_shape("j_ids", j_ids, (m,))
    if float(stride_f) <= 0:
        raise ValueError(f"stride_f must be > 0, got {stride_f}")
    if int(window) < 3 or int(window) % 2 == 0:
        raise ValueError(f"window must be odd and >= 3, got {window}")
    dev = w_pt0_i.device
    b_ids, i_ids, j_ids = (t.to(dev).long() for t in (b_ids, i_ids, j_ids))
    offset = w_pt0_i[b_ids, i_ids] - pt1_i.to(dev)[b_ids, j_ids]
    return offset / float(stride_f) / float(int(window) // 2)
