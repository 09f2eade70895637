"""Image pairs -> matched pairs: run a matcher on an image-pair dataset, yield match items.

:class:`MatchedPairs` turns the items of an image-pair dataset (``image0``, ``image1``,
optional ``mask0`` / ``mask1``, ``K0``, ``K1``, ``T_0to1``, ``pair_id``; e.g.
:class:`~twoview.data.ScanNet1500`) into items of the synthetic per-match contract (``x0``,
``x1`` (N, 2), ``tau`` (N, 4), ``mask`` (N,)), so :func:`twoview.evaluation.evaluate` and
every estimator run on them unchanged.

The matcher is passed in as an object (layering: ``data`` never imports ``models``); it is
called as ``matcher(image0, image1, mask0, mask1)`` and must return a
:class:`twoview.models.matchers.Matches` (anything with ``kpts0``, ``kpts1``, ``select`` and
``padded``). Match order: the matcher's order is kept, never shuffled (for SIFT, the order of
the image-0 keypoints), so OpenCV's order-dependent RANSAC gives reproducible numbers
(docs/NOTES.md, "OpenCV behaviour").

Example:
    >>> ds = MatchedPairs(ScanNet1500(root), SIFTMatcher(), max_matches=4096)
    >>> res = evaluate(build("magsac"), ds)
"""

from __future__ import annotations

import time
from typing import Any

import torch
from torch.utils.data import Dataset

__all__ = ["IMAGE_KEYS", "MatchedPairs"]

IMAGE_KEYS = ("image0", "image1", "mask0", "mask1", "depth0", "depth1")
"""Item keys that :class:`MatchedPairs` drops unless ``keep_images``."""


def _valid_hw(item: dict[str, Any], view: int) -> tuple[float, float]:
    """(H, W) of the valid region of an image: the mask's extent, else the image size."""
    mask = item.get(f"mask{view}")
    if mask is not None:
        m = torch.as_tensor(mask).bool()
        rows, cols = torch.nonzero(m.any(1)).ravel(), torch.nonzero(m.any(0)).ravel()
        if rows.numel():
            return float(rows[-1] + 1), float(cols[-1] + 1)
    h, w = item[f"image{view}"].shape[-2:]
    return float(h), float(w)


class MatchedPairs(Dataset):
    """A matched view of an image-pair dataset: item ``i`` = matcher(dataset[i]).

    Args:
        dataset: indexable image-pair dataset (items as described in the module docstring).
        matcher: callable ``(image0, image1, mask0, mask1) -> Matches`` (e.g.
            :class:`twoview.models.matchers.SIFTMatcher`).
        max_matches: padded length N; a pair with more matches keeps the N most confident
            (``tau[:, 0]``), in their original order.
        border_px: drop matches within this many pixels of the valid image border in either
            view (0: keep all; the protocol value belongs in the benchmark config).
        keep_images: keep the image (and mask / depth) tensors in the items.
        cache: keep the matched items in memory (several estimators on one instance match
            each pair once).

    Each item holds the dataset item's keys (minus :data:`IMAGE_KEYS` unless
    ``keep_images``) plus ``x0``, ``x1``: (N, 2) float32 pixels of the dataset's images (the
    frame of ``K0``, ``K1``); ``tau``: (N, 4) float32; ``mask``: (N,) bool; ``num_matches``:
    int, matches before truncation; ``match_time_s``: float seconds spent matching;
    ``tau_schema``: the matcher's tuple of tau channel names, when it names them.
    """

    def __init__(
        self,
        dataset: Any,
        matcher: Any,
        max_matches: int = 4096,
        border_px: float = 0.0,
        keep_images: bool = False,
        cache: bool = False,
    ) -> None:
        super().__init__()
        if int(max_matches) < 1:
            raise ValueError(f"max_matches must be >= 1, got {max_matches}")
        if float(border_px) < 0:
            raise ValueError(f"border_px must be >= 0, got {border_px}")
        if not callable(matcher):
            raise TypeError(f"matcher must be callable, got {type(matcher).__name__}")
        self.dataset = dataset
        self.matcher = matcher
        self.max_matches = int(max_matches)
        self.border_px = float(border_px)
        self.keep_images = bool(keep_images)
        schema = getattr(matcher, "tau_schema", None)
        self.tau_schema = None if schema is None else tuple(schema)
        self.name = str(getattr(dataset, "name", type(dataset).__name__))
        self._cache: dict[int, dict[str, Any]] | None = {} if cache else None

    def __len__(self) -> int:
        return len(self.dataset)

    def _border_keep(self, item: dict[str, Any], matches: Any) -> torch.Tensor:
        keep = torch.ones(len(matches.kpts0), dtype=torch.bool)
        b = self.border_px
        for view, kpts in ((0, matches.kpts0), (1, matches.kpts1)):
            h, w = _valid_hw(item, view)
            keep &= (kpts[:, 0] >= b) & (kpts[:, 1] >= b)
            keep &= (kpts[:, 0] <= w - 1 - b) & (kpts[:, 1] <= h - 1 - b)
        return keep

    def __getitem__(self, index: int) -> dict[str, Any]:
        index = int(index)
        if self._cache is not None and index in self._cache:
            return dict(self._cache[index])
        item = self.dataset[index]
        start = time.perf_counter()
        matches = self.matcher(item["image0"], item["image1"], item.get("mask0"),
                               item.get("mask1"))
        if not (hasattr(matches, "padded") and hasattr(matches, "select")):
            raise TypeError(f"{type(self.matcher).__name__} returned "
                            f"{type(matches).__name__}; expected twoview.models.matchers.Matches")
        if getattr(matches, "batch_size", 1) != 1:
            raise ValueError(f"matcher returned {matches.batch_size} pairs for one item")
        if self.border_px > 0:
            matches = matches.select(self._border_keep(item, matches))
        padded = matches.padded(self.max_matches)
        elapsed = time.perf_counter() - start
        out = {k: v for k, v in item.items() if self.keep_images or k not in IMAGE_KEYS}
        out.update({
            "x0": padded["x0"][0],
            "x1": padded["x1"][0],
            "tau": padded["tau"][0],
            "mask": padded["mask"][0],
            "num_matches": int(padded["num_matches"][0]),
            "match_time_s": float(elapsed),
        })
        if self.tau_schema is not None:
            out["tau_schema"] = self.tau_schema
        if self._cache is not None:
            self._cache[index] = out
            return dict(out)
        return out

    def __repr__(self) -> str:
        return (f"MatchedPairs({self.dataset!r}, matcher={self.matcher!r}, "
                f"max_matches={self.max_matches}, border_px={self.border_px})")
