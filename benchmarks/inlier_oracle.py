#!/usr/bin/env python
"""Headroom of match weighting: estimators on all matches and on the true inliers only.

Every row runs twice on the same pairs: on each pair's matches as the benchmark gives them,
and with only its ground-truth inliers kept (the items' ``is_inlier``; the outliers are
masked out, nothing else changes). The second run is an oracle that no weighting of the
matches can beat by much where the labels are geometric (a match cache's labels come from
depth: transfer error >= 3 px): what an estimator gains there bounds what a learned
weighting could add on top of it. The synthetic benchmarks also label as outliers some
matches that lie on their epipolar line (harmless to the pose), so there the oracle loses
information and bounds nothing. ``--far-px PX`` adds a third run that removes only the far
outliers (Sampson distance to the GT pose >= PX): where it gains as much as the oracle, the
headroom lies in outliers a correct pose's residuals reject, not in near-epipolar ones.
Prints the tables and the gain per row; writes JSON.

The pairs are the first ``--num-pairs`` of a synthetic benchmark (``--benchmark``), of a
match cache (``--cache DIR``, e.g. ``<data.match_cache_dir>/test`` for ``rendered_lg``), or
of an image benchmark of eval.py (``--eval "benchmark=pairs data.root=DIR matcher=sift"``,
the same matches and match cache as eval.py). Pairs without labels (real photographs with
only a GT pose) count a match as a true inlier when its Sampson distance to the GT epipolar
geometry is under ``--epipolar-px``. Rows are built from their conf/estimator configs;
``learned`` needs ``--ckpt``.

Usage:
    python benchmarks/inlier_oracle.py --cache DIR/test --estimators poselib,learned --ckpt CKPT
    python benchmarks/inlier_oracle.py --eval "benchmark=pairs data.root=DIR matcher=sift" \
        --epipolar-px 2 --estimators poselib
    python benchmarks/inlier_oracle.py --cache DIR/test --estimators poselib \
        --set poselib.threshold_px=1
    python benchmarks/inlier_oracle.py --cache DIR/val --estimators poselib --far-px 2
    python benchmarks/inlier_oracle.py --quick   # 8 synthetic pairs, classic rows: a smoke run
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path
from typing import Any

import torch
import yaml
from hydra import compose, initialize_config_dir
from hydra.utils import instantiate
from ihls import resolve_device, write_json

from twoview.data import MatchCacheDataset, SyntheticTwoView
from twoview.errors import UsageError
from twoview.evaluation import BenchmarkResult, evaluate, format_table
from twoview.metrics import gt_sampson_px
from twoview.runner import build_estimator, config_dir, estimator_config


def inliers_only(pair: dict[str, Any], epipolar_px: float | None = None) -> dict[str, Any]:
    """The pair with its mask cut to the ground-truth inliers: its ``is_inlier`` labels,
    or with ``epipolar_px`` the matches within that Sampson distance (px) of the GT pose.

    Raises:
        ValueError: when the pair has no ``is_inlier`` labels and no ``epipolar_px`` is given.
    """
    if epipolar_px is not None:
        one = {k: torch.as_tensor(pair[k])[None] for k in ("K0", "K1", "T_0to1")}
        dist = gt_sampson_px(torch.as_tensor(pair["x0"])[None],
                             torch.as_tensor(pair["x1"])[None], one)[0]
        return {**pair, "mask": pair["mask"].bool() & (dist < epipolar_px)}
    if "is_inlier" not in pair:
        raise ValueError(f"pair {pair.get('pair_id', '?')}: no is_inlier labels, no oracle "
                         "(give --epipolar-px to label by the GT pose)")
    return {**pair, "mask": pair["mask"].bool() & pair["is_inlier"].bool()}


def far_outliers_removed(pair: dict[str, Any], far_px: float) -> dict[str, Any]:
    """The pair with its mask cut to its ``is_inlier`` matches plus the outliers within
    ``far_px`` (Sampson distance, pixels) of the GT epipolar geometry.

    Raises:
        ValueError: when the pair has no ``is_inlier`` labels.
    """
    if "is_inlier" not in pair:
        raise ValueError(f"pair {pair.get('pair_id', '?')}: no is_inlier labels, --far-px "
                         "needs them")
    near = inliers_only(pair, far_px)["mask"]
    return {**pair, "mask": pair["mask"].bool() & (pair["is_inlier"].bool() | near)}


def parse_overrides(items: list[str], names: list[str]) -> dict[str, dict[str, Any]]:
    """``["poselib.threshold_px=1"]`` -> ``{"poselib": {"threshold_px": 1}}`` (values read
    as YAML), for rows in ``names`` only.

    Raises:
        ValueError: for an item without ``NAME.KEY=VALUE`` or a NAME that is not a row.
    """
    out: dict[str, dict[str, Any]] = {}
    for item in items:
        target, sep, value = item.partition("=")
        name, dot, key = target.partition(".")
        if not (sep and dot and key):
            raise ValueError(f"--set {item!r}: expected NAME.KEY=VALUE")
        if name not in names:
            raise ValueError(f"--set {item!r}: {name!r} is not one of --estimators")
        out.setdefault(name, {})[key] = yaml.safe_load(value)
    return out


def load_pairs(args: argparse.Namespace) -> tuple[str, list[dict[str, Any]]]:
    n = 8 if args.quick else args.num_pairs
    if args.cache is not None:
        dataset: Any = MatchCacheDataset(args.cache)
        name = f"{args.cache.parent.name}/{args.cache.name}"
    elif args.eval is not None:
        with initialize_config_dir(config_dir=str(config_dir()), version_base=None):
            cfg = compose("eval", overrides=args.eval.split())
        dataset = instantiate(cfg.benchmark.dataset)
        name = f"{cfg.benchmark.name} ({args.eval})"
    else:
        dataset = SyntheticTwoView(args.benchmark, seed=0)
        name = args.benchmark
    return name, [dataset[i] for i in range(min(n, len(dataset)))]


def add_pair_and_row_arguments(ap: argparse.ArgumentParser, estimators: str) -> None:
    """The arguments that pick the pairs (read by :func:`load_pairs`) and the estimator rows
    (``--estimators``, default ``estimators``; ``--set``, ``--ckpt``, ``--device``,
    ``--batch-size``); benchmarks/sampler_seeds.py takes the same ones."""
    ap.add_argument("--benchmark", default="synthetic_hard", help="a synthetic benchmark")
    ap.add_argument("--cache", type=Path, default=None,
                    help="a match cache split directory instead (e.g. DIR/test)")
    ap.add_argument("--eval", default=None,
                    help="an image benchmark instead, as eval.py overrides (quoted)")
    ap.add_argument("--num-pairs", type=int, default=500)
    ap.add_argument("--estimators", default=estimators,
                    help="comma-separated conf/estimator configs")
    ap.add_argument("--set", action="append", default=[], metavar="NAME.KEY=VALUE",
                    help="override a row's config, e.g. poselib.threshold_px=1 (repeatable)")
    ap.add_argument("--ckpt", default=None, help="checkpoint of the learned row")
    ap.add_argument("--device", default="cpu", help="device of the learned row (cpu, cuda)")
    ap.add_argument("--batch-size", type=int, default=32)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    add_pair_and_row_arguments(ap, "magsac_px,poselib")
    ap.add_argument("--epipolar-px", type=float, default=None,
                    help="label true inliers by their Sampson distance (px) to the GT pose")
    ap.add_argument("--far-px", type=float, default=None,
                    help="also run with only the outliers beyond this Sampson distance (px) "
                         "to the GT pose removed")
    ap.add_argument("--quick", action="store_true", help="8 pairs: a smoke run")
    ap.add_argument("--out", type=Path, default=Path("benchmarks/results/inlier_oracle.json"))
    args = ap.parse_args(sys.argv[1:] if argv is None else argv)
    resolve_device(args.device, "inlier_oracle.py")
    names = [n for n in args.estimators.split(",") if n]
    if "learned" in names and args.ckpt is None:
        ap.error("the learned row needs --ckpt")
    try:
        overrides = parse_overrides(args.set, names)
    except ValueError as err:
        ap.error(str(err))
    torch.set_num_threads(1)
    benchmark, pairs = load_pairs(args)
    runs = {"all matches": pairs}
    try:
        oracle = runs["true inliers only"] = [inliers_only(p, args.epipolar_px) for p in pairs]
        if args.far_px is not None:
            far = f"outliers beyond {args.far_px:g} px removed"
            runs[far] = [far_outliers_removed(p, args.far_px) for p in pairs]
    except ValueError as err:
        ap.error(str(err))

    results: dict[str, list[BenchmarkResult]] = {label: [] for label in runs}
    for name in names:
        try:
            cfg = estimator_config(name, overrides.get(name))
        except UsageError as err:
            ap.error(f"--set: {err}")
        if name == "learned":
            cfg.ckpt, cfg.device = args.ckpt, args.device
        est = build_estimator(cfg)
        for label, items in runs.items():
            res = evaluate(est, items, batch_size=args.batch_size, progress=False,
                           benchmark=f"{benchmark} ({label})")
            res.estimator = name
            results[label].append(res)
    for label, rows in results.items():
        print(f"## {label}: the first {len(pairs)} pairs of {benchmark}\n")
        print(format_table(rows, markdown=True) + "\n")
    gains = {r.estimator: 100 * (o.auc[5] - r.auc[5])
             for r, o in zip(results["all matches"], results["true inliers only"], strict=True)}
    for name, gain in gains.items():
        print(f"AUC@5 gain with the true inliers only, {name}: {gain:+.2f}")
    far_gains = {}
    if args.far_px is not None:
        far_gains = {r.estimator: 100 * (f.auc[5] - r.auc[5])
                     for r, f in zip(results["all matches"], results[far], strict=True)}
        for name, gain in far_gains.items():
            print(f"AUC@5 gain with the {far}, {name}: {gain:+.2f}")
    inlier_share = [float(o["mask"].sum()) / max(float(p["mask"].sum()), 1.0)
                    for p, o in zip(pairs, oracle, strict=True)]
    print(f"median share of true inliers: {100 * float(torch.tensor(inlier_share).median()):.1f}%"
          + (f" (Sampson distance to the GT pose < {args.epipolar_px:g} px)"
             if args.epipolar_px is not None else ""))
    record = {"benchmark": benchmark, "num_pairs": len(pairs), "ckpt": args.ckpt,
              "epipolar_px": args.epipolar_px, "overrides": overrides,
              "median_inlier_share": float(torch.tensor(inlier_share).median()),
              "command": " ".join(["python", "benchmarks/inlier_oracle.py",
                                   *(sys.argv[1:] if argv is None else argv)]),
              "rows": {label: [{**r.to_json_dict(), "per_pair": None} for r in rows]
                       for label, rows in results.items()},
              "auc5_gain": gains, "far_px": args.far_px, "auc5_gain_far": far_gains}
    write_json(args.out, record)
    return 0


if __name__ == "__main__":
    sys.exit(main())
