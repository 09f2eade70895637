"""Build a match cache: run a matcher once per pair of a depth-carrying dataset, store shards.

The cache is a folder of npz shards plus ``manifest.json`` (read by
:class:`twoview.data.match_cache.MatchCacheDataset`). Shard ``k`` holds pairs
``[k * shard_size, min((k + 1) * shard_size, num_pairs))``; its per-match arrays are the
pairs' matches concatenated (``offsets`` (P + 1,) delimits them), its per-pair arrays are
stacked. Per pair: the matched keypoints ``x0``, ``x1`` (n, 2) in pixels, ``tau`` (n, 4),
the ground-truth labels of every match from depth (:func:`label_matches`: ``err_px``,
``err_sampson``, ``gt_known``, ``is_inlier``), ``K0``, ``K1``, ``T_0to1``, ``x0_gt``,
``x1_gt`` (V, 2) ground-truth correspondences, ``image_size``, ``num_matches``,
``match_time_s`` and ``pair_id``.

The manifest records the identity ``config`` (the matcher's and the dataset's configs as
given by the caller, plus the labelling settings), the matcher's ``tau_schema``, the code
commit and, per finished shard, its range and sha256. Building is resumable: a shard listed
in the manifest with a matching checksum is kept, anything else is (re)built; shards and the
manifest are written atomically, so a kill loses at most the shards in progress (one per
worker: ``workers`` processes may match shards in parallel). A folder
built with another ``config`` is refused (one-line ``ValueError``), so configurations never
mix; ``num_pairs`` may grow between runs (pairs are deterministic in their index).

The matcher is an object (layering: ``data`` never imports ``models``), called as
``matcher(image0, image1, mask0, mask1)`` and returning a ``Matches`` with ``kpts0``,
``kpts1``, ``tau`` and ``tau_schema`` (e.g. :class:`twoview.models.matchers.LightGlueMatcher`).

Example:
    >>> build_match_cache("cache/test", RenderedTwoView("test", num_pairs=300, ...),
    ...                   LightGlueMatcher("aliked"), config={"matcher": ..., "dataset": ...})
"""

from __future__ import annotations

import hashlib
import json
import os
import time
from concurrent.futures import ProcessPoolExecutor, as_completed
from multiprocessing import get_context
from pathlib import Path
from typing import Any

import numpy as np
import torch
from tqdm import tqdm

from twoview.data.supervised import WithGTMatches
from twoview.errors import UsageError
from twoview.geometry import fundamental_from_essential, sampson_distance, skew, warp_with_depth

__all__ = ["MANIFEST", "build_match_cache", "file_sha256", "label_matches"]

MANIFEST = "manifest.json"
FORMAT = 1


def file_sha256(path: str | Path) -> str:
    """Hex sha256 of a file's bytes."""
    digest = hashlib.sha256()
    with open(path, "rb") as fh:
        for block in iter(lambda: fh.read(1 << 20), b""):
            digest.update(block)
    return digest.hexdigest()


def label_matches(item: dict[str, Any], x0: torch.Tensor, x1: torch.Tensor,
                  inlier_px: float = 3.0, depth_tol: float = 1e-2) -> dict[str, np.ndarray]:
    """Ground-truth labels of matches of a depth-carrying pair.

    Each keypoint is warped into the other view through its own depth
    (:func:`twoview.geometry.warp_with_depth`, occlusion-checked against the other depth).
    ``err_px`` is the larger of the two transfer errors where both warps are valid, the valid
    one where only one is, and inf where none is (``gt_known`` False: the match stays an
    outlier). ``err_sampson`` is the Sampson distance to the ground-truth F (always known).

    Args:
        item: with ``depth0``, ``depth1`` (H, W), ``K0``, ``K1`` (3, 3), ``T_0to1`` (4, 4).
        x0, x1: (n, 2) matched pixels.
        inlier_px: ``is_inlier = err_px < inlier_px``.
        depth_tol: relative depth tolerance of the occlusion check.

    Returns:
        ``err_px``, ``err_sampson``: (n,) float32; ``gt_known``, ``is_inlier``: (n,) bool.
    """
    if x0.ndim != 2 or x0.shape[-1] != 2 or x1.shape != x0.shape:
        raise ValueError(f"x0, x1: expected matching (n, 2), got {tuple(x0.shape)}, "
                         f"{tuple(x1.shape)}")
    f64 = torch.float64
    d0, d1 = (torch.as_tensor(item[k]).to(f64)[None] for k in ("depth0", "depth1"))
    K0, K1 = (torch.as_tensor(item[k]).to(f64)[None] for k in ("K0", "K1"))
    T = torch.as_tensor(item["T_0to1"]).to(f64)[None]
    fwd, ok_f = warp_with_depth(x0.to(f64)[None], d0, d1, K0, K1, T, depth_tol=depth_tol)
    bwd, ok_b = warp_with_depth(x1.to(f64)[None], d1, d0, K1, K0, torch.linalg.inv(T),
                                depth_tol=depth_tol)
    e_f = (fwd[0] - x1.to(f64)).norm(dim=-1)
    e_b = (bwd[0] - x0.to(f64)).norm(dim=-1)
    ok_f, ok_b = ok_f[0], ok_b[0]
    inf = torch.full_like(e_f, float("inf"))
    err = torch.where(ok_f & ok_b, torch.maximum(e_f, e_b),
                      torch.where(ok_f, e_f, torch.where(ok_b, e_b, inf)))
    F = fundamental_from_essential(skew(T[:, :3, 3]) @ T[:, :3, :3], K0, K1)
    samp = sampson_distance(x0.to(f64)[None], x1.to(f64)[None], F)[0]
    return {"err_px": err.float().numpy(), "err_sampson": samp.float().numpy(),
            "gt_known": (ok_f | ok_b).numpy(), "is_inlier": (err < float(inlier_px)).numpy()}


def _atomic_write(path: Path, write: Any) -> None:
    tmp = path.with_name(f"{path.name}.{os.getpid()}.tmp")
    write(tmp)
    os.replace(tmp, path)


def _save_manifest(root: Path, manifest: dict[str, Any]) -> None:
    _atomic_write(root / MANIFEST,
                  lambda p: p.write_text(json.dumps(manifest, indent=1, sort_keys=True) + "\n"))


def _differences(a: Any, b: Any, prefix: str = "") -> list[str]:
    """Dotted keys where two JSON-like configs differ."""
    if isinstance(a, dict) and isinstance(b, dict):
        out = []
        for key in sorted(set(a) | set(b)):
            out += _differences(a.get(key), b.get(key), f"{prefix}{key}.")
        return out
    return [] if a == b else [prefix.rstrip(".") or "<root>"]


def _match_pair(item: dict[str, Any], matcher: Any, labels: dict[str, Any]
                ) -> tuple[dict[str, np.ndarray], tuple[str, ...] | None]:
    start = time.perf_counter()
    m = matcher(item["image0"], item["image1"], item.get("mask0"), item.get("mask1"))
    elapsed = time.perf_counter() - start
    x0, x1, tau = m.kpts0.float(), m.kpts1.float(), m.tau.float()
    rec = {"x0": x0.numpy(), "x1": x1.numpy(), "tau": tau.numpy(),
           **label_matches(item, x0, x1, labels["inlier_px"], labels["depth_tol"]),
           "match_time_s": np.float64(elapsed), "num_matches": np.int64(len(x0))}
    for key in ("K0", "K1", "T_0to1", "x0_gt", "x1_gt", "image_size"):
        rec[key] = torch.as_tensor(item[key]).numpy()
    schema = getattr(m, "tau_schema", None)
    return rec, None if schema is None else tuple(schema)


RAGGED = ("x0", "x1", "tau", "err_px", "err_sampson", "gt_known", "is_inlier")
PER_PAIR = ("K0", "K1", "T_0to1", "x0_gt", "x1_gt", "image_size", "match_time_s",
            "num_matches")


def _write_shard(path: Path, records: list[dict[str, np.ndarray]], pair_ids: list[str]) -> None:
    counts = [len(r["x0"]) for r in records]
    arrays = {k: np.concatenate([r[k] for r in records]) for k in RAGGED}
    arrays.update({k: np.stack([r[k] for r in records]) for k in PER_PAIR})
    arrays["offsets"] = np.concatenate([[0], np.cumsum(counts)]).astype(np.int64)
    arrays["pair_id"] = np.array(pair_ids, dtype=np.str_)

    def write(tmp: Path) -> None:
        with open(tmp, "wb") as fh:
            np.savez(fh, **arrays)

    _atomic_write(path, write)


def _build_shard(root: Path, data: Any, matcher: Any, labels: dict[str, Any], a: int, b: int,
                 on_pair: Any = None) -> tuple[dict[str, Any], list[str] | None]:
    """Match pairs ``[a, b)`` into their shard file; returns its manifest entry and schema."""
    records, ids, schema = [], [], None
    for i in range(a, b):
        item = data[i]
        rec, pair_schema = _match_pair(item, matcher, labels)
        if records and pair_schema != schema:
            raise UsageError(f"matcher tau schema {pair_schema} of pair {i} differs from "
                             f"{schema} of pair {a}")
        schema = pair_schema
        records.append(rec)
        ids.append(str(item.get("pair_id", i)))
        if on_pair is not None:
            on_pair(1)
    name = f"shard_{a:06d}_{b:06d}.npz"
    _write_shard(root / name, records, ids)
    return ({"file": name, "start": a, "stop": b, "sha256": file_sha256(root / name),
             "match_time_s": float(sum(r["match_time_s"] for r in records))},
            None if schema is None else list(schema))


_WORKER_STATE: dict[str, Any] = {}


def _build_shard_in_worker(a: int, b: int) -> tuple[dict[str, Any], list[str] | None]:
    state = _WORKER_STATE
    return _build_shard(state["root"], state["data"], state["matcher"], state["labels"], a, b)


def build_match_cache(
    out_dir: str | Path, dataset: Any, matcher: Any, config: dict[str, Any],
    num_pairs: int | None = None, shard_size: int = 20, num_gt: int = 1024,
    inlier_px: float = 3.0, depth_tol: float = 1e-2, commit: str | None = None,
    progress: bool = True, workers: int = 1,
) -> dict[str, Any]:
    """Match the first ``num_pairs`` pairs of ``dataset`` into the cache at ``out_dir``.

    Args:
        out_dir: the cache folder (created; ``~`` expanded).
        dataset: depth-carrying image-pair dataset (``image0``, ``image1``, ``depth0``,
            ``depth1``, ``K0``, ``K1``, ``T_0to1``, ``pair_id``; e.g.
            :class:`twoview.data.RenderedTwoView`).
        matcher: callable ``(image0, image1, mask0, mask1) -> Matches`` (module docstring).
        config: JSON-serialisable identity of the matcher and the dataset (without the
            dataset's length); a folder built with another one is refused.
        num_pairs: pairs to have in the cache (None: ``len(dataset)``).
        shard_size: pairs per shard (the most a kill loses).
        num_gt: V, ground-truth correspondences per pair (``x0_gt``, ``x1_gt``).
        inlier_px: transfer error below which a match is an inlier (:func:`label_matches`).
        depth_tol: relative depth tolerance of the occlusion checks.
        commit: the code commit, recorded in the manifest.
        progress: show a progress bar.
        workers: processes matching shards in parallel (forked, one torch thread each; 1:
            in this process, with its threads).

    Returns:
        The manifest written.

    Raises:
        ValueError: a different configuration in ``out_dir``, or bad sizes.
    """
    n = len(dataset) if num_pairs is None else int(num_pairs)
    if n < 1 or n > len(dataset) or int(shard_size) < 1 or int(workers) < 1:
        raise UsageError(f"num_pairs must lie in [1, {len(dataset)}] and shard_size, workers "
                         f">= 1, got {num_pairs}, {shard_size}, {workers}")
    root = Path(out_dir).expanduser()
    root.mkdir(parents=True, exist_ok=True)
    labels = {"inlier_px": float(inlier_px), "depth_tol": float(depth_tol),
              "num_gt": int(num_gt), "shard_size": int(shard_size)}
    identity = json.loads(json.dumps({**config, "labels": labels}, sort_keys=True))
    manifest: dict[str, Any] = {"format": FORMAT, "config": identity, "shards": [],
                                "tau_schema": None}
    if (root / MANIFEST).exists():
        old = json.loads((root / MANIFEST).read_text())
        diff = _differences(old.get("config"), identity)
        if diff:
            raise UsageError(f"match cache {root} was built with another configuration "
                             f"(differs in {', '.join(diff[:4])}); use another folder or "
                             f"delete it")
        manifest.update(old)
    manifest.update({"num_pairs": n, "git_commit": commit})
    kept = {(s["start"], s["stop"]): s for s in manifest["shards"]
            if (root / s["file"]).is_file() and file_sha256(root / s["file"]) == s["sha256"]}
    size = int(shard_size)
    ranges = [(a, min(a + size, n)) for a in range(0, n, size)]
    manifest["shards"] = [kept[r] for r in ranges if r in kept]
    todo = [r for r in ranges if r not in kept]
    data = WithGTMatches(dataset, num=int(num_gt), depth_tol=float(depth_tol))
    bar = tqdm(total=sum(b - a for a, b in todo), desc=f"match cache {root.name}", unit="pair",
               disable=not progress)

    def finish(shard: dict[str, Any], schema: list[str] | None) -> None:
        if schema is not None:
            if manifest["tau_schema"] is not None and schema != manifest["tau_schema"]:
                raise UsageError(f"matcher tau schema {schema} differs from the cache's "
                                 f"{manifest['tau_schema']}")
            manifest["tau_schema"] = schema
        manifest["shards"].append(shard)
        manifest["shards"].sort(key=lambda s: s["start"])
        _save_manifest(root, manifest)

    if int(workers) <= 1 or len(todo) <= 1:
        for a, b in todo:
            finish(*_build_shard(root, data, matcher, labels, a, b, bar.update))
    else:
        # fork, so the matcher and the dataset reach the workers without pickling (torch
        # resets its thread pool in a forked child, as for DataLoader workers)
        _WORKER_STATE.update(root=root, data=data, matcher=matcher, labels=labels)
        try:
            with ProcessPoolExecutor(max_workers=int(workers), mp_context=get_context("fork"),
                                     initializer=torch.set_num_threads, initargs=(1,)) as pool:
                jobs = {pool.submit(_build_shard_in_worker, a, b): b - a for a, b in todo}
                for job in as_completed(jobs):
                    finish(*job.result())
                    bar.update(jobs[job])
        finally:
            _WORKER_STATE.clear()
    bar.close()
    _save_manifest(root, manifest)
    return manifest
