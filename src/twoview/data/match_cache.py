"""A built match cache as a dataset: a real matcher's matches, with labels from depth.

:class:`MatchCacheDataset` reads the shards and ``manifest.json`` that
:func:`twoview.data.match_cache_build.build_match_cache` (``scripts/build_match_cache.py``)
writes, checks every shard's sha256 against the manifest, and serves items with the keys of
:class:`twoview.data.SyntheticTwoView`, so the geometry-head modules, the losses and
:func:`twoview.evaluation.evaluate` run on them unchanged. Its ``tau_schema`` (and so the
tau width) is the matcher's, read from the manifest.

Example:
    >>> ds = MatchCacheDataset("~/.cache/twoview/match_cache/rendered_lg/test")
    >>> item = ds[0]; item["x0"].shape, item["tau_schema"][0]
    (torch.Size([2048, 2]), 'aliked_lightglue.confidence')
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np
import torch
from torch.utils.data import Dataset

from twoview.data.match_cache_build import MANIFEST, file_sha256
from twoview.errors import UsageError
from twoview.geometry import skew

__all__ = ["BUILD_COMMAND", "MatchCacheDataset", "read_manifest"]

BUILD_COMMAND = ("python scripts/build_match_cache.py matcher=aliked_lightglue "
                 "data=rendered_photo split=<train|val|test> num_pairs=N out_dir=<dir>")
"""How to build a cache (named in the error when one is missing)."""


def read_manifest(root: str | Path) -> dict[str, Any]:
    """The manifest of the cache at ``root``.

    Raises:
        FileNotFoundError: one line naming the folder and the builder command.
    """
    path = Path(root).expanduser() / MANIFEST
    if not path.is_file():
        raise FileNotFoundError(f"no match cache at {path.parent} (no {MANIFEST}); build it "
                                f"with: {BUILD_COMMAND}")
    return json.loads(path.read_text())


PAD_MULTIPLE = 64
"""Items are padded to a multiple of this many rows (not to ``max_matches``): a batch is
padded to its longest item by :func:`twoview.data.collate_pairs`, so the head never runs on
thousands of padding rows."""


class MatchCacheDataset(Dataset):
    """Items of a built match cache, at most ``max_matches`` matches each.

    Args:
        root: the cache folder (``~`` expanded).
        max_matches: the most matches per item; a pair with more keeps the ``max_matches``
            most confident (``tau[:, 0]``), in their original order.
        num_pairs: use the first ``num_pairs`` pairs (None: all the cache holds).
        verify: check each shard's sha256 against the manifest when it is first read.
        name: benchmark name (:func:`twoview.evaluation.evaluate`).
        hardness: whether the cached pairs must have been rendered with a hardness
            (``data=rendered_photo_hard``: True), without one (False) or either (None), so
            that a benchmark never reads the other preset's cache under its name.

    Raises:
        FileNotFoundError: no cache at ``root`` (names the builder command).
        ValueError: more pairs asked than cached, a shard whose checksum differs, or a
            manifest without a tau schema.

    Each item (M = the kept matches rounded up to a multiple of :data:`PAD_MULTIPLE`, at
    most ``max_matches``, at least 8; V = the cache's ``num_gt``; padded rows zero, ``mask``
    and ``is_inlier`` False): ``x0``, ``x1``: (M, 2) float32 pixels; ``tau``: (M, 4) float32
    (the matcher's channels, ``tau_schema``); ``mask``, ``is_inlier``: (M,) bool (labels
    from depth, for metrics and tests only); ``outlier_type``: (M,) int8, 0 inlier, 1
    outlier (a real matcher's outliers are not typed); ``err_px``: (M,) float32 transfer
    error (inf where unknown or padded); ``K0``, ``K1``: (3, 3); ``T_0to1``: (4, 4);
    ``F_gt``: (3, 3) unit Frobenius norm; ``E_gt``: (3, 3) ``[t/|t|]x R``; ``x0_gt``,
    ``x1_gt``: (V, 2) float32 depth-verified correspondences; ``noise_px``: float, median
    transfer error of the inliers; ``outlier_ratio``: float; ``pair_id``: str;
    ``image_size``: (2,) int64 ``(H, W)``; ``tau_schema``: tuple of 4 names;
    ``num_matches``: int, matches before truncation; ``match_time_s``: float.
    """

    def __init__(self, root: str | Path, max_matches: int = 2048, num_pairs: int | None = None,
                 verify: bool = True, name: str = "rendered_lg",
                 hardness: bool | None = None) -> None:
        super().__init__()
        if int(max_matches) < 8:
            raise UsageError(f"max_matches must be >= 8, got {max_matches}")
        self.root = Path(root).expanduser()
        self.manifest = read_manifest(self.root)
        if not self.manifest.get("tau_schema"):
            raise UsageError(f"match cache {self.root}: the manifest names no tau schema")
        self.tau_schema = tuple(self.manifest["tau_schema"])
        dataset = (self.manifest.get("config") or {}).get("dataset") or {}
        hard = bool(dataset.get("hardness"))
        if hardness is not None and hard != bool(hardness):
            raise UsageError(f"match cache {self.root}: its pairs were rendered "
                             f"{'with' if hard else 'without'} a hardness, benchmark {name} "
                             f"needs them {'with' if hardness else 'without'}; point "
                             "data.match_cache_dir at the right cache")
        self.shards = sorted(self.manifest["shards"], key=lambda s: s["start"])
        have = 0
        for s in self.shards:  # contiguous from 0
            if s["start"] != have:
                break
            have = s["stop"]
        if num_pairs is not None and int(num_pairs) > have:
            raise UsageError(f"match cache {self.root} holds {have} finished pairs, "
                             f"{num_pairs} asked; build more with: {BUILD_COMMAND}")
        self.num_pairs = have if num_pairs is None else int(num_pairs)
        self.max_matches = int(max_matches)
        self.verify = bool(verify)
        self.name = name
        self._loaded: dict[int, dict[str, np.ndarray]] = {}

    @property
    def tau_width(self) -> int:
        """Number of tau channels of the cache's matcher."""
        return len(self.tau_schema)

    def __len__(self) -> int:
        return self.num_pairs

    def _shard(self, index: int) -> tuple[dict[str, np.ndarray], int]:
        for k, s in enumerate(self.shards):
            if s["start"] <= index < s["stop"]:
                if k not in self._loaded:
                    path = self.root / s["file"]
                    if self.verify and file_sha256(path) != s["sha256"]:
                        raise UsageError(f"match cache shard {path}: sha256 differs from the "
                                         "manifest; rebuild it (the builder resumes)")
                    with np.load(path) as z:
                        self._loaded[k] = {key: z[key] for key in z.files}
                return self._loaded[k], index - s["start"]
        raise IndexError(f"pair {index} is in no shard of {self.root}")

    def _kept(self, z: dict[str, np.ndarray], j: int) -> np.ndarray:
        """Rows of pair ``j`` of shard ``z`` that an item keeps: all, or the ``max_matches``
        most confident (tau channel 0), in their stored order."""
        a, b = int(z["offsets"][j]), int(z["offsets"][j + 1])
        if b - a <= self.max_matches:
            return np.arange(a, b)
        top = np.argsort(-z["tau"][a:b, 0], kind="stable")[:self.max_matches]
        return a + np.sort(top)

    def outlier_ratios(self) -> np.ndarray:
        """(num_pairs,) float64 outlier ratio of each pair's kept matches (the items'
        ``outlier_ratio``), read from the shards without building the items."""
        out = np.zeros(self.num_pairs)
        for index in range(self.num_pairs):
            z, j = self._shard(index)
            keep = self._kept(z, j)
            out[index] = 1.0 - z["is_inlier"][keep].mean() if len(keep) else 0.0
        return out

    def __getitem__(self, index: int) -> dict[str, Any]:
        index = int(index)
        if not 0 <= index < len(self):
            raise IndexError(f"index {index} out of range for {len(self)} pairs")
        z, j = self._shard(index)
        keep = self._kept(z, j)
        k = len(keep)
        m = min(max(-(-k // PAD_MULTIPLE) * PAD_MULTIPLE, 8), max(self.max_matches, k, 8))

        def pad(key: str, dtype: Any, fill: float = 0) -> torch.Tensor:
            src = z[key][keep]
            out = np.full((m, *src.shape[1:]), fill, dtype=dtype)
            out[:k] = src
            return torch.from_numpy(out)

        inl = z["is_inlier"][keep]
        err = z["err_px"][keep]
        T = torch.from_numpy(z["T_0to1"][j].astype(np.float32))
        t = T[:3, 3].double()
        E = skew((t / t.norm())[None])[0] @ T[:3, :3].double()
        K0 = torch.from_numpy(z["K0"][j].astype(np.float32))
        K1 = torch.from_numpy(z["K1"][j].astype(np.float32))
        F = torch.linalg.inv(K1.double()).T @ E @ torch.linalg.inv(K0.double())
        F = F / F.norm()
        F = F * torch.sign(F.flatten()[F.abs().argmax()])
        mask = np.zeros(m, dtype=bool)
        mask[:k] = True
        is_inlier = pad("is_inlier", bool)
        return {
            "x0": pad("x0", np.float32), "x1": pad("x1", np.float32),
            "tau": pad("tau", np.float32),
            "mask": torch.from_numpy(mask),
            "is_inlier": is_inlier,
            "outlier_type": (torch.from_numpy(mask) & ~is_inlier).to(torch.int8),
            "err_px": pad("err_px", np.float32, fill=np.inf),
            "K0": K0, "K1": K1, "T_0to1": T,
            "F_gt": F.float(), "E_gt": E.float(),
            "x0_gt": torch.from_numpy(z["x0_gt"][j].astype(np.float32)),
            "x1_gt": torch.from_numpy(z["x1_gt"][j].astype(np.float32)),
            "noise_px": float(np.median(err[inl])) if inl.any() else 0.0,
            "outlier_ratio": float(1.0 - inl.mean()) if k else 0.0,
            "pair_id": str(z["pair_id"][j]),
            "image_size": torch.from_numpy(z["image_size"][j].astype(np.int64)),
            "tau_schema": self.tau_schema,
            "num_matches": int(z["num_matches"][j]),
            "match_time_s": float(z["match_time_s"][j]),
        }

    def __repr__(self) -> str:
        return (f"MatchCacheDataset({str(self.root)!r}, max_matches={self.max_matches}, "
                f"num_pairs={self.num_pairs})")
