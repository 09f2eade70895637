"""Batch collation for two-view items with padded per-match arrays."""

from __future__ import annotations

import numbers
from collections.abc import Sequence
from typing import Any

import numpy as np
import torch

__all__ = ["collate_pairs"]


def _pad_stack(tensors: list[torch.Tensor], key: str) -> torch.Tensor:
    """Stack tensors, zero-padding dim 0 to the longest (zeros: mask/is_inlier become False)."""
    if all(t.shape == tensors[0].shape for t in tensors):
        return torch.stack(tensors)
    if any(t.dim() == 0 for t in tensors) or any(
        t.shape[1:] != tensors[0].shape[1:] or t.dtype != tensors[0].dtype for t in tensors
    ):
        shapes = [tuple(t.shape) for t in tensors]
        raise ValueError(f"collate_pairs: cannot pad {key!r}, shapes {shapes} differ beyond dim 0")
    length = max(t.shape[0] for t in tensors)
    out = tensors[0].new_zeros((len(tensors), length, *tensors[0].shape[1:]))
    for i, t in enumerate(tensors):
        out[i, : t.shape[0]] = t
    return out


def collate_pairs(items: Sequence[dict[str, Any]]) -> dict[str, Any]:
    """Collate a list of two-view items into a batch.

    Tensors (and numpy arrays) are stacked into ``(B, ...)``; when their first dimension differs
    (e.g. items padded to different ``max_matches``) they are zero-padded to the longest, so the
    padded rows have ``mask`` False and ``is_inlier`` False. Python numbers become a 1-D tensor
    (``float64`` for floats), strings (``pair_id``) stay a list of str, anything else a list.

    Args:
        items: B dicts with the same keys, e.g. :class:`~twoview.data.SyntheticTwoView` items.

    Returns:
        dict with the same keys, batched.

    Raises:
        ValueError: empty input, differing keys, or shapes that differ beyond dim 0.
    """
    if len(items) == 0:
        raise ValueError("collate_pairs: empty batch")
    keys = list(items[0].keys())
    for it in items[1:]:
        if set(it.keys()) != set(keys):
            raise ValueError(f"collate_pairs: items have different keys: {keys} vs {list(it)}")
    batch: dict[str, Any] = {}
    for key in keys:
        values = [it[key] for it in items]
        first = values[0]
        if isinstance(first, torch.Tensor | np.ndarray):
            batch[key] = _pad_stack([torch.as_tensor(v) for v in values], key)
        elif isinstance(first, bool | np.bool_):
            batch[key] = torch.tensor(values, dtype=torch.bool)
        elif isinstance(first, numbers.Integral):
            batch[key] = torch.tensor(values, dtype=torch.int64)
        elif isinstance(first, numbers.Real):
            batch[key] = torch.tensor(values, dtype=torch.float64)
        else:
            batch[key] = list(values)
    return batch
