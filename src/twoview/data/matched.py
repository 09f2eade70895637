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
the image-0 keypoints), so OpenCV's RANSAC, whose result depends on the match order even with
``cv2.setRNGSeed``, is reproducible.

Caching, as glue-factory does: with ``cache_dir`` the matched fields of each pair are stored
on disk as ``<cache_dir>/<key>/<pair>.pt``, where ``<key>`` (:attr:`MatchedPairs.cache_key`)
hashes everything that determines them: the matcher's ``repr`` (its constructor settings),
the size and modification time of its ``weights`` file if it names one, the dataset class
and image size, ``max_matches`` and ``border_px``. Comparing several estimators on one
benchmark (or rerunning it) thus runs the matcher once per pair. A matcher whose ``repr``
holds a memory address cannot be keyed and is never disk-cached (a warning says so). Delete
the folder after changing a matcher's code. :meth:`MatchedPairs.prepare` matches the first
pairs up front with a progress bar.

Example:
    >>> ds = MatchedPairs(ScanNet1500(root), SIFTMatcher(), max_matches=4096)
    >>> res = evaluate(build("magsac"), ds)
"""

from __future__ import annotations

import hashlib
import json
import logging
import os
import re
import time
from pathlib import Path
from typing import Any

import torch
from torch.utils.data import Dataset
from tqdm import tqdm

from twoview.errors import UsageError

__all__ = ["IMAGE_KEYS", "MatchedPairs"]

IMAGE_KEYS = ("image0", "image1", "mask0", "mask1", "depth0", "depth1")
"""Item keys that :class:`MatchedPairs` drops unless ``keep_images``."""

MATCH_KEYS = ("x0", "x1", "tau", "mask", "num_matches", "match_time_s")
"""Item keys :class:`MatchedPairs` adds (and stores in its caches)."""

log = logging.getLogger(__name__)

_ADDRESS = re.compile(r"0x[0-9a-fA-F]{6,}")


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
        cache_dir: folder of the on-disk match cache (see the module docstring; ``~`` is
            expanded); None: no disk cache.

    Each item holds the dataset item's keys (minus :data:`IMAGE_KEYS` unless
    ``keep_images``) plus ``x0``, ``x1``: (N, 2) float32 pixels of the dataset's images (the
    frame of ``K0``, ``K1``); ``tau``: (N, 4) float32; ``mask``: (N,) bool; ``num_matches``:
    int, matches before truncation; ``match_time_s``: float seconds spent matching (on a
    disk-cache hit: when the pair was matched); ``tau_schema``: the matcher's tuple of tau
    channel names, when it names them.
    """

    def __init__(
        self,
        dataset: Any,
        matcher: Any,
        max_matches: int = 4096,
        border_px: float = 0.0,
        keep_images: bool = False,
        cache: bool = False,
        cache_dir: str | Path | None = None,
    ) -> None:
        super().__init__()
        if int(max_matches) < 1:
            raise UsageError(f"max_matches must be >= 1, got {max_matches}")
        if float(border_px) < 0:
            raise UsageError(f"border_px must be >= 0, got {border_px}")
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
        self.cache_dir: Path | None = None
        if cache_dir is not None:
            if _ADDRESS.search(repr(matcher)):
                log.warning("match cache off: repr(%s) holds a memory address, so it cannot "
                            "key the cache", type(matcher).__name__)
            else:
                self.cache_dir = Path(cache_dir).expanduser() / self.cache_key

    @property
    def cache_key(self) -> str:
        """16 hex digits hashing what determines the matches (see the module docstring)."""
        weights = getattr(self.matcher, "weights", None)
        stamp = None
        if weights is not None and Path(str(weights)).is_file():
            st = Path(str(weights)).stat()
            stamp = [st.st_size, st.st_mtime_ns]
        size = getattr(self.dataset, "image_size", None)
        spec = {"matcher": repr(self.matcher), "weights": [str(weights), stamp],
                "dataset": type(self.dataset).__name__,
                "image_size": None if size is None else str(size),
                "max_matches": self.max_matches, "border_px": self.border_px}
        return hashlib.sha256(json.dumps(spec, sort_keys=True).encode()).hexdigest()[:16]

    def _cache_path(self, pair_id: str) -> Path:
        assert self.cache_dir is not None
        safe = re.sub(r"[^A-Za-z0-9._-]+", "_", pair_id)[:80]
        digest = hashlib.sha1(pair_id.encode()).hexdigest()[:8]
        return self.cache_dir / f"{safe}-{digest}.pt"

    def _load(self, path: Path) -> dict[str, Any] | None:
        try:
            data = torch.load(path, map_location="cpu", weights_only=True)
        except FileNotFoundError:
            return None
        except Exception as err:  # a truncated or foreign file: rematch and overwrite it
            log.warning("ignoring unreadable match cache file %s (%s)", path, err)
            return None
        if not isinstance(data, dict) or set(data) != set(MATCH_KEYS):
            log.warning("ignoring match cache file %s with unexpected keys", path)
            return None
        return data

    def _store(self, path: Path, fields: dict[str, Any]) -> None:
        path.parent.mkdir(parents=True, exist_ok=True)
        tmp = path.with_name(f"{path.name}.{os.getpid()}.tmp")
        torch.save(fields, tmp)
        os.replace(tmp, path)  # atomic: a reader never sees half a file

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
        path = None
        if self.cache_dir is not None:
            path = self._cache_path(str(item.get("pair_id", index)))
            fields = self._load(path)
            if fields is not None:
                return self._finish(index, item, fields)
        fields = self._match(item)
        if path is not None:
            self._store(path, fields)
        return self._finish(index, item, fields)

    def _match(self, item: dict[str, Any]) -> dict[str, Any]:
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
        return {
            "x0": padded["x0"][0].contiguous(),
            "x1": padded["x1"][0].contiguous(),
            "tau": padded["tau"][0].contiguous(),
            "mask": padded["mask"][0].contiguous(),
            "num_matches": int(padded["num_matches"][0]),
            "match_time_s": float(elapsed),
        }

    def _finish(self, index: int, item: dict[str, Any], fields: dict[str, Any]) -> dict[str, Any]:
        out = {k: v for k, v in item.items() if self.keep_images or k not in IMAGE_KEYS}
        out.update(fields)
        if self.tau_schema is not None:
            out["tau_schema"] = self.tau_schema
        if self._cache is not None:
            self._cache[index] = out
            return dict(out)
        return out

    def prepare(self, max_pairs: int | None = None, progress: bool = True) -> None:
        """Match the first ``max_pairs`` pairs now (None: all), with a progress bar.

        Pairs already in a cache are only loaded. Without any cache the in-memory one is
        turned on, so later ``__getitem__`` calls do not rematch.
        """
        if self._cache is None and self.cache_dir is None:
            self._cache = {}
        n = len(self) if max_pairs is None else min(int(max_pairs), len(self))
        name = getattr(self.matcher, "name", type(self.matcher).__name__)
        for i in tqdm(range(n), desc=f"matching {self.name} ({name})", unit="pair",
                      disable=not progress):
            self[i]

    def __repr__(self) -> str:
        return (f"MatchedPairs({self.dataset!r}, matcher={self.matcher!r}, "
                f"max_matches={self.max_matches}, border_px={self.border_px}, "
                f"cache_dir={None if self.cache_dir is None else str(self.cache_dir)!r})")
