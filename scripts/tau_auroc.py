#!/usr/bin/env python
"""Per-channel AUROC of a match cache's tau for inlier against outlier (labels from depth).

Usage:
    python scripts/tau_auroc.py ~/.cache/twoview/match_cache/rendered_lg/test [--out FILE.json]

Prints one line per tau channel: its name, the AUROC (higher value = inlier; below 0.5 means
low values mark the inliers, as for a descriptor distance) and the counts of inliers and
outliers over all cached matches.
"""

from __future__ import annotations

import argparse
import json
import sys

import torch

from twoview.data import MatchCacheDataset
from twoview.metrics import channel_auroc


def main(argv: list[str] | None = None) -> dict:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("cache", help="a match cache folder (with manifest.json)")
    parser.add_argument("--out", help="write the figures as JSON here")
    args = parser.parse_args(argv)
    try:
        ds = MatchCacheDataset(args.cache, max_matches=1 << 20)
    except (FileNotFoundError, ValueError) as err:
        sys.exit(f"tau_auroc.py: {err}")
    taus, labels = [], []
    for i in range(len(ds)):
        item = ds[i]
        taus.append(item["tau"][item["mask"]])
        labels.append(item["is_inlier"][item["mask"]])
    tau, inl = torch.cat(taus), torch.cat(labels)
    aurocs = channel_auroc(tau, inl)
    result = {"cache": str(ds.root), "pairs": len(ds), "inliers": int(inl.sum()),
              "outliers": int((~inl).sum()),
              "auroc": dict(zip(ds.tau_schema, aurocs, strict=True))}
    print(f"{len(ds)} pairs, {result['inliers']} inliers, {result['outliers']} outliers")
    for name, value in result["auroc"].items():
        print(f"{name:40s} AUROC {value:.3f}")
    if args.out:
        with open(args.out, "w") as fh:
            json.dump(result, fh, indent=2)
    return result


if __name__ == "__main__":
    main()
