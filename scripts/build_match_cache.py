#!/usr/bin/env python
"""Build a match cache: a pretrained matcher's matches of rendered pairs, labelled from depth.

Usage (Hydra overrides; conf/build_match_cache.yaml):
    python scripts/build_match_cache.py matcher=aliked_lightglue data=rendered_photo \
        split=test num_pairs=300 [out_dir=DIR] [shard_size=20] [workers=2]

Resumable: rerun the same command after a kill (finished shards are kept), or with a larger
``num_pairs`` to extend the cache. A folder built with another configuration is refused.
The work is :func:`twoview.data.match_cache_build.build_match_cache`.
"""

from __future__ import annotations

import subprocess
from pathlib import Path

import hydra
from hydra.utils import instantiate
from omegaconf import DictConfig, OmegaConf

from twoview.data.match_cache_build import build_match_cache
from twoview.errors import UsageError, one_line_errors

REPO = Path(__file__).resolve().parents[1]


def _commit() -> str | None:
    try:
        out = subprocess.run(["git", "rev-parse", "HEAD"], cwd=REPO, capture_output=True,
                             text=True, timeout=10).stdout.strip()
    except (OSError, subprocess.SubprocessError):
        return None
    return out or None


def build(cfg: DictConfig) -> dict:
    """Instantiate the matcher and the split's dataset; build the cache at ``cfg.out_dir``."""
    if cfg.split not in ("train", "val", "test") or cfg.data.get(cfg.split) is None:
        raise UsageError(f"split must be train, val or test with a data.{cfg.split} config, "
                         f"got {cfg.split!r}")
    ds_cfg = OmegaConf.to_container(cfg.data[cfg.split], resolve=True)
    ds_cfg["num_pairs"] = max(int(cfg.num_pairs), int(ds_cfg.get("num_pairs", 0)))
    dataset = instantiate(ds_cfg)
    matcher = instantiate(cfg.matcher)
    identity = {"matcher": OmegaConf.to_container(cfg.matcher, resolve=True),
                "dataset": {k: v for k, v in ds_cfg.items() if k != "num_pairs"}}
    manifest = build_match_cache(cfg.out_dir, dataset, matcher, identity,
                                 num_pairs=int(cfg.num_pairs), shard_size=int(cfg.shard_size),
                                 num_gt=int(cfg.num_gt), inlier_px=float(cfg.inlier_px),
                                 depth_tol=float(cfg.depth_tol), commit=_commit(),
                                 progress=bool(cfg.progress), workers=int(cfg.workers))
    secs = sum(s["match_time_s"] for s in manifest["shards"])
    pairs = sum(s["stop"] - s["start"] for s in manifest["shards"])
    print(f"match cache {cfg.out_dir}: {pairs} pairs in {len(manifest['shards'])} shards; "
          f"matcher {secs / max(pairs, 1):.2f} s/pair")
    return manifest


@hydra.main(version_base="1.3", config_path="../conf", config_name="build_match_cache")
def main(cfg: DictConfig) -> None:
    with one_line_errors("build_match_cache.py"):
        build(cfg)


if __name__ == "__main__":
    main()
