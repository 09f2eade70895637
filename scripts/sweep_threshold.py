#!/usr/bin/env python
"""Sweep one estimator parameter (by default ``threshold_px``) on the synthetic validation stream.

Each value is evaluated on the same pairs, drawn from the ``val`` stream (its own seed
stream, disjoint from every benchmark's) with the generation settings of a benchmark
preset (``--preset synthetic_hard``: that split's outlier ratio and outlier mix, not its
pairs). The value with the highest AUC@5 (ties: AUC@10, then the smaller value) is
reported as the choice. Test splits are refused: a default chosen here must never have
seen a benchmark pair.

Usage:
    python scripts/sweep_threshold.py --estimator poselib --values 0.5,1,1.5,2,3 \
        --split val --preset synthetic_hard --num-pairs 200 --out sweep_poselib.json
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import sys
from pathlib import Path
from typing import Any

from twoview.data import SPLITS, SyntheticTwoView
from twoview.data.synthetic_config import resolve_split
from twoview.estimators import available_estimators, build
from twoview.evaluation import BenchmarkResult, evaluate, format_table

TEST_SPLITS = ("synthetic_easy", "synthetic_hard", "synthetic_extreme")
"""Benchmark splits: never swept on."""


def preset_overrides(preset: str) -> dict[str, Any]:
    """Generation settings of ``preset`` that differ from the ``val`` split (minus its size)."""
    base, target = SPLITS["val"], SPLITS[resolve_split(preset)]
    return {f.name: getattr(target, f.name) for f in dataclasses.fields(target)
            if f.name != "num_pairs" and getattr(target, f.name) != getattr(base, f.name)}


def validation_pairs(split: str, preset: str | None, num_pairs: int, seed: int) -> list[dict]:
    """The first ``num_pairs`` items of the validation stream, generated once.

    Raises:
        ValueError: for a benchmark (test) split.
    """
    name = resolve_split(split)
    if name in TEST_SPLITS:
        raise ValueError(f"split {split!r} is a benchmark (test) split; sweep on 'val' or "
                         "'train' and use --preset for the benchmark's settings")
    overrides = preset_overrides(preset) if preset else {}
    ds = SyntheticTwoView(name, seed=seed, num_pairs=num_pairs, **overrides)
    return [ds[i] for i in range(len(ds))]


def choose(rows: list[dict[str, Any]]) -> float:
    """The value with the highest AUC@5, then AUC@10, then the smallest value."""
    return min(rows, key=lambda r: (-r["auc@5"], -r["auc@10"], r["value"]))["value"]


def sweep(estimator: str, param: str, values: list[float], pairs: list[dict],
          benchmark: str, progress: bool = False) -> tuple[list[dict], list[BenchmarkResult]]:
    """Evaluate ``build(estimator, **{param: v})`` on ``pairs`` for each value."""
    rows, results = [], []
    for v in values:
        res = evaluate(build(estimator, **{param: v}), pairs, progress=progress,
                       benchmark=f"{benchmark} {param}={v:g}")
        auc = res.auc
        rows.append({"value": v, "auc@5": 100 * auc[5], "auc@10": 100 * auc[10],
                     "auc@20": 100 * auc[20], "median_error": res.median_error,
                     "failures": res.failures, "ms_per_pair": res.ms_per_pair})
        results.append(res)
    return rows, results


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--estimator", required=True, choices=available_estimators())
    ap.add_argument("--param", default="threshold_px", help="constructor argument to sweep")
    ap.add_argument("--values", required=True, help="comma-separated values, e.g. 0.5,1,2")
    ap.add_argument("--split", default="val", help="validation stream (never a test split)")
    ap.add_argument("--preset", default="synthetic_hard",
                    help="take the generation settings of this split ('' for none)")
    ap.add_argument("--num-pairs", type=int, default=200)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--out", type=Path, default=None, help="write the table as JSON here")
    ap.add_argument("--progress", action="store_true", help="show a progress bar per value")
    argv = sys.argv[1:] if argv is None else list(argv)
    args = ap.parse_args(argv)

    values = [float(v) for v in args.values.split(",") if v.strip()]
    if not values:
        ap.error("--values is empty")
    try:
        pairs = validation_pairs(args.split, args.preset or None, args.num_pairs, args.seed)
    except ValueError as err:
        ap.error(str(err))
    label = f"{resolve_split(args.split)}" + (f"[{args.preset}]" if args.preset else "")
    rows, results = sweep(args.estimator, args.param, values, pairs, label, args.progress)
    chosen = choose(rows)
    print(format_table(results))
    print(f"chosen {args.estimator} {args.param} = {chosen:g} (highest AUC@5 on {label}, "
          f"{len(pairs)} pairs, seed {args.seed})")
    if args.out is not None:
        record = {"estimator": args.estimator, "param": args.param, "split": args.split,
                  "preset": args.preset, "num_pairs": len(pairs), "seed": args.seed,
                  "command": " ".join(["python", "scripts/sweep_threshold.py", *argv]),
                  "rows": rows, "chosen": chosen}
        args.out.parent.mkdir(parents=True, exist_ok=True)
        args.out.write_text(json.dumps(record, indent=2) + "\n")
        print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
