"""The matcher slot: images in, :class:`Matches` out (shared by SIFT and LoFTR).

Every matcher is called as ``matcher(image0, image1, mask0=None, mask1=None) -> Matches``
with images as (H, W) uint8 / float arrays or (B, 1, H, W) float tensors in [0, 1]; matches
are flat over the batch, LoFTR style (``batch_idx`` says which pair a match belongs to), in
pixel coordinates of the images given, and each pair's matches come in a deterministic order.

:func:`pad_matches` turns them into the per-match item contract of the datasets
(``x0``, ``x1`` (N, 2), ``tau`` (N, 4), ``mask`` (N,)), which the estimators and
:func:`twoview.evaluation.evaluate` consume.

Example:
    >>> m = SIFTMatcher()(img0, img1)
    >>> padded = m.padded(2048)
    >>> padded["x0"].shape, padded["mask"].sum()
    (torch.Size([1, 2048, 2]), tensor(713))
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np
import torch
from torch import Tensor

__all__ = ["TAU_CHANNELS", "Matcher", "Matches", "as_image_batch", "pad_matches"]

TAU_CHANNELS = 4
"""Side-feature channels per match: ``[confidence, d_2, d_cos, scale_or_std]``."""


@dataclass
class Matches:
    """Matches of B image pairs, flattened over the batch.

    Attributes:
        kpts0: (M, 2) float32 pixel coordinates ``(u, v)`` in image 0.
        kpts1: (M, 2) float32 matching pixel coordinates in image 1.
        batch_idx: (M,) int64 pair index in ``[0, batch_size)``, non-decreasing.
        tau: (M, 4) float32 side features ``[conf, d_2, d_cos, std]`` (the matcher's
            docstring says what each channel holds).
        batch_size: number B of pairs (pairs may have no match).
        tau_schema: the 4 channel names of ``tau`` (the matcher's ``tau_schema``; a head
            refuses tau of another schema), or None when unnamed.
    """

    kpts0: Tensor
    kpts1: Tensor
    batch_idx: Tensor
    tau: Tensor
    batch_size: int = 1
    tau_schema: tuple[str, ...] | None = None

    def __post_init__(self) -> None:
        m = self.kpts0.shape[0]
        shapes = {"kpts0": (m, 2), "kpts1": (m, 2), "batch_idx": (m,),
                  "tau": (m, TAU_CHANNELS)}
        for key, shape in shapes.items():
            if tuple(getattr(self, key).shape) != shape:
                raise ValueError(f"Matches.{key}: expected shape {shape}, got "
                                 f"{tuple(getattr(self, key).shape)}")
        if m and (int(self.batch_idx.min()) < 0 or int(self.batch_idx.max()) >= self.batch_size):
            raise ValueError(f"Matches.batch_idx must lie in [0, {self.batch_size})")
        if self.tau_schema is not None:
            self.tau_schema = tuple(str(c) for c in self.tau_schema)
            if len(self.tau_schema) != TAU_CHANNELS:
                raise ValueError(f"Matches.tau_schema: expected {TAU_CHANNELS} channel names, "
                                 f"got {self.tau_schema}")

    def __len__(self) -> int:
        return int(self.kpts0.shape[0])

    def counts(self) -> Tensor:
        """(B,) int64 number of matches per pair."""
        return torch.bincount(self.batch_idx, minlength=self.batch_size)

    def pair(self, b: int) -> Matches:
        """The matches of pair ``b`` alone (``batch_size`` 1, ``batch_idx`` zeros)."""
        sel = self.batch_idx == int(b)
        return Matches(self.kpts0[sel], self.kpts1[sel], torch.zeros_like(self.batch_idx[sel]),
                       self.tau[sel], batch_size=1, tau_schema=self.tau_schema)

    def select(self, keep: Tensor) -> Matches:
        """The matches where the (M,) bool ``keep`` is True, order kept."""
        keep = torch.as_tensor(keep, dtype=torch.bool)
        return Matches(self.kpts0[keep], self.kpts1[keep], self.batch_idx[keep],
                       self.tau[keep], batch_size=self.batch_size, tau_schema=self.tau_schema)

    def padded(self, max_matches: int | None = None) -> dict[str, Tensor]:
        """:func:`pad_matches` of these matches."""
        return pad_matches(self, max_matches)

    def to_dict(self) -> dict[str, Any]:
        """The plain-dict form (glue-factory style), tensors shared."""
        return {"kpts0": self.kpts0, "kpts1": self.kpts1, "batch_idx": self.batch_idx,
                "tau": self.tau, "batch_size": self.batch_size, "tau_schema": self.tau_schema}


def pad_matches(matches: Matches, max_matches: int | None = None,
                min_length: int | None = None) -> dict[str, Tensor]:
    """Pad each pair's matches into the (B, N, ...) per-match contract of the datasets.

    A pair with more than ``max_matches`` matches keeps the ``max_matches`` of highest
    confidence ``tau[:, 0]`` (ties: lower index first), still in their original order. The
    padding is differentiable: the outputs keep the autograd graph of ``kpts0``, ``kpts1``
    and ``tau`` (the end-to-end stage trains the matcher through them).

    Args:
        matches: matches of B pairs.
        max_matches: the cap on the matches kept per pair (None: no cap).
        min_length: None pads to N = ``max_matches`` exactly (the largest count, at least
            1, when ``max_matches`` is None), so fixed-size items collate; an int pads to
            N = max(largest kept count, ``min_length``) instead (e.g. 8 rows for the
            8-point solve, without ``max_matches`` rows of padding per batch).

    Returns:
        dict with ``x0``, ``x1``: (B, N, 2) float32; ``tau``: (B, N, 4) float32; ``mask``:
        (B, N) bool, True on real matches (padded rows are zero); ``num_matches``: (B,)
        int64 matches per pair before truncation. On the device of ``matches.kpts0``.

    Raises:
        ValueError: when ``max_matches < 1`` or ``min_length < 1``.
    """
    if max_matches is not None and int(max_matches) < 1:
        raise ValueError(f"max_matches must be >= 1, got {max_matches}")
    if min_length is not None and int(min_length) < 1:
        raise ValueError(f"min_length must be >= 1, got {min_length}")
    b, dev = matches.batch_size, matches.kpts0.device
    batch_idx = matches.batch_idx.to(dev)
    counts = torch.bincount(batch_idx, minlength=b)
    cap = len(matches) if max_matches is None else int(max_matches)
    # rank of each match inside its pair by decreasing confidence (stable: ties by index)
    order = torch.argsort(matches.tau[:, 0].detach().to(dev), descending=True, stable=True)
    order = order[torch.argsort(batch_idx[order], stable=True)]
    starts = torch.cumsum(counts, 0) - counts
    rank = torch.empty_like(order)
    rank[order] = torch.arange(order.numel(), device=dev) - starts[batch_idx[order]]
    kept = torch.nonzero(rank < cap).flatten()  # ascending index: the original order
    kept_b = batch_idx[kept]
    kept_counts = torch.bincount(kept_b, minlength=b)
    by_pair = torch.argsort(kept_b, stable=True)
    slot = torch.empty_like(kept)
    slot[by_pair] = (torch.arange(kept.numel(), device=dev)
                     - (torch.cumsum(kept_counts, 0) - kept_counts)[kept_b[by_pair]])
    largest = int(kept_counts.max()) if b else 0
    if min_length is not None:
        n = max(largest, int(min_length))
    else:
        n = max(largest, 1) if max_matches is None else int(max_matches)
    f32 = torch.float32
    out: dict[str, Tensor] = {}
    for key, value in (("x0", matches.kpts0), ("x1", matches.kpts1), ("tau", matches.tau)):
        pad = torch.zeros(b, n, value.shape[-1], dtype=f32, device=dev)
        out[key] = pad.index_put((kept_b, slot), value[kept].to(dev, f32))
    mask = torch.zeros(b, n, dtype=torch.bool, device=dev)
    out["mask"] = mask.index_put((kept_b, slot), torch.ones_like(kept_b, dtype=torch.bool))
    out["num_matches"] = counts.to(torch.int64)
    return out


def as_image_batch(image: Any, name: str = "image") -> Tensor:
    """Normalise an image argument to a (B, 1, H, W) float32 tensor in [0, 1].

    Args:
        image: (H, W) uint8 or float array / tensor (uint8 in [0, 255], float in [0, 1]),
            (1, H, W), or (B, 1, H, W) float tensor in [0, 1].
        name: argument name for error messages.

    Raises:
        ValueError: for other shapes.
    """
    t = torch.as_tensor(np.ascontiguousarray(image) if isinstance(image, np.ndarray) else image)
    if t.dtype == torch.uint8:
        t = t.to(torch.float32) / 255.0
    elif not t.is_floating_point():
        raise ValueError(f"{name}: expected uint8 or float pixels, got {t.dtype}")
    t = t.detach().to("cpu", torch.float32)
    if t.numel() and float(t.max()) > 1.0 + 1e-6:
        raise ValueError(f"{name}: float images must lie in [0, 1] (max {float(t.max()):.3g}); "
                         "pass uint8 for [0, 255]")
    if t.dim() == 2:
        t = t[None, None]
    elif t.dim() == 3 and t.shape[0] == 1:
        t = t[None]
    if t.dim() != 4 or t.shape[1] != 1:
        raise ValueError(f"{name}: expected (H, W), (1, H, W) or (B, 1, H, W) grayscale, "
                         f"got shape {tuple(t.shape)}")
    return t


def _as_mask_batch(mask: Any, image: Tensor, name: str) -> Tensor | None:
    if mask is None:
        return None
    m = torch.as_tensor(mask).to("cpu", torch.bool)
    while m.dim() < 3:
        m = m[None]
    if m.dim() == 4 and m.shape[1] == 1:
        m = m[:, 0]
    want = (image.shape[0], *image.shape[-2:])
    if tuple(m.shape) != want:
        raise ValueError(f"{name}: expected shape {want}, got {tuple(m.shape)}")
    return m


class Matcher:
    """Base class of the matchers: input normalisation around :meth:`_match`.

    Subclasses set ``name`` and ``tau_schema`` (the names of their 4 tau channels) and
    implement :meth:`_match` on (B, 1, H, W) float32 images in [0, 1] and optional (B, H, W)
    bool validity masks (keypoints only where True).
    """

    name: str = "base"
    tau_schema: tuple[str, ...] | None = None

    def __call__(
        self, image0: Any, image1: Any, mask0: Any = None, mask1: Any = None
    ) -> Matches:
        """Match image0 against image1 (pair-wise over the batch).

        Args:
            image0: (H0, W0), (1, H0, W0) or (B, 1, H0, W0) grayscale image(s).
            image1: image(s) of view 1, same batch size B.
            mask0: optional (H0, W0) or (B, H0, W0) bool valid-pixel mask of image0.
            mask1: optional valid-pixel mask of image1.

        Returns:
            Matches of the B pairs in pixel coordinates of the given images.

        Raises:
            ValueError: on malformed shapes or differing batch sizes.
        """
        im0 = as_image_batch(image0, "image0")
        im1 = as_image_batch(image1, "image1")
        if im0.shape[0] != im1.shape[0]:
            raise ValueError(f"batch sizes differ: {im0.shape[0]} vs {im1.shape[0]}")
        return self._match(im0, im1, _as_mask_batch(mask0, im0, "mask0"),
                           _as_mask_batch(mask1, im1, "mask1"))

    def _match(
        self, image0: Tensor, image1: Tensor, mask0: Tensor | None, mask1: Tensor | None
    ) -> Matches:
        raise NotImplementedError

    def __repr__(self) -> str:
        params = ", ".join(f"{k}={v!r}" for k, v in vars(self).items() if not k.startswith("_"))
        return f"{type(self).__name__}({params})"
