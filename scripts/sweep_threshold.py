#!/usr/bin/env python
"""Sweep one estimator parameter (by default ``threshold_px``) on the synthetic validation stream.

Each value is evaluated on the same pairs, drawn from the ``val`` stream (its own seed
stream, disjoint from every benchmark's) with the generation settings of a benchmark
preset (``--preset synthetic_hard``: that split's outlier ratio and outlier mix, not its
pairs). The value with the highest AUC@5 (ties: AUC@10, then the smaller value) is
reported as the choice. Test splits are refused: a default chosen here must never have
seen a benchmark pair.

A trained estimator takes ``--ckpt``; ``--grid "a=1,2;b=3,4"`` sweeps every combination of
several constructor arguments (a speed/accuracy curve: the table has ms/pair), and with
``--reference "a=2,b=4"`` the choice is the fastest combination whose AUC@5 is at least the
reference's (the current default's) instead of the most accurate one.

Usage:
    python scripts/sweep_threshold.py --estimator poselib --values 0.5,1,1.5,2,3 \
        --split val --preset synthetic_hard --num-pairs 200 --out sweep_poselib.json
    python scripts/sweep_threshold.py --estimator learned --ckpt last.ckpt --batch-size 32 \
        --grid "num_hypotheses=128,512,4096;eval_iterations=0,8;polish_iterations=3,10" \
        --reference "num_hypotheses=4096,eval_iterations=8,polish_iterations=10"
"""

from __future__ import annotations

import argparse
import dataclasses
import itertools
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


def choose_fastest(rows: list[dict[str, Any]], reference: dict[str, Any]) -> dict[str, Any]:
    """The fastest row whose AUC@5 is at least that of the row with ``reference`` settings.

    Raises:
        ValueError: when no row has the reference settings.
    """
    ref = [r for r in rows if r["settings"] == reference]
    if not ref:
        raise ValueError(f"--reference {reference} is not one of the swept combinations")
    good = [r for r in rows if r["auc@5"] >= ref[0]["auc@5"]]
    return min(good, key=lambda r: r["ms_per_pair"])


def parse_value(text: str) -> int | float | str:
    """'3' -> 3, '0.5' -> 0.5, 'poselib' -> 'poselib'."""
    try:
        value = float(text)
    except ValueError:
        return text.strip()
    return int(value) if value.is_integer() and "." not in text else value


def parse_settings(text: str, sep: str) -> dict[str, list[int | float]]:
    """'a=1,2;b=3' (sep ';') -> {'a': [1, 2], 'b': [3]}."""
    out: dict[str, list[int | float]] = {}
    for part in filter(None, (p.strip() for p in text.split(sep))):
        name, _, values = part.partition("=")
        if not name or not values:
            raise ValueError(f"expected name=v1,v2,...; got {part!r}")
        out[name.strip()] = [parse_value(v) for v in values.split(",") if v.strip()]
    return out


def _row(res: BenchmarkResult, **extra: Any) -> dict[str, Any]:
    auc = res.auc
    return {**extra, "auc@5": 100 * auc[5], "auc@10": 100 * auc[10], "auc@20": 100 * auc[20],
            "median_error": res.median_error, "failures": res.failures,
            "ms_per_pair": res.ms_per_pair}


def sweep(estimator: str, param: str, values: list[float], pairs: list[dict],
          benchmark: str, progress: bool = False) -> tuple[list[dict], list[BenchmarkResult]]:
    """Evaluate ``build(estimator, **{param: v})`` on ``pairs`` for each value."""
    rows, results = [], []
    for v in values:
        res = evaluate(build(estimator, **{param: v}), pairs, progress=progress,
                       benchmark=f"{benchmark} {param}={v:g}")
        rows.append(_row(res, value=v))
        results.append(res)
    return rows, results


def sweep_grid(estimator: str, grid: dict[str, list[Any]], pairs: list[dict], benchmark: str,
               fixed: dict[str, Any] | None = None, batch_size: int = 1,
               progress: bool = False) -> tuple[list[dict], list[BenchmarkResult]]:
    """Evaluate ``build(estimator, **fixed, **combination)`` for every combination of
    ``grid``, ``batch_size`` pairs per call."""
    rows, results = [], []
    names = list(grid)
    for combo in itertools.product(*(grid[k] for k in names)):
        settings = dict(zip(names, combo, strict=True))
        label = " ".join(f"{k}={v}" for k, v in settings.items())
        res = evaluate(build(estimator, **(fixed or {}), **settings), pairs, progress=progress,
                       batch_size=batch_size, benchmark=f"{benchmark} {label}")
        rows.append(_row(res, settings=settings))
        results.append(res)
        print(f"{label}: AUC@5 {rows[-1]['auc@5']:.2f}, {rows[-1]['ms_per_pair']:.1f} ms/pair",
              flush=True)
    return rows, results


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--estimator", required=True, choices=available_estimators())
    ap.add_argument("--param", default="threshold_px", help="constructor argument to sweep")
    ap.add_argument("--values", default=None, help="comma-separated values, e.g. 0.5,1,2")
    ap.add_argument("--grid", default=None,
                    help="several arguments, every combination: 'a=1,2;b=3,4' (not with --values)")
    ap.add_argument("--reference", default=None,
                    help="with --grid: 'a=1,b=3'; choose the fastest combination at least as "
                         "accurate (AUC@5) as this one")
    ap.add_argument("--ckpt", default=None, help="checkpoint of a trained (learned) estimator")
    ap.add_argument("--batch-size", type=int, default=1, help="pairs per estimate_batch call")
    ap.add_argument("--split", default="val", help="validation stream (never a test split)")
    ap.add_argument("--preset", default="synthetic_hard",
                    help="take the generation settings of this split ('' for none)")
    ap.add_argument("--num-pairs", type=int, default=200)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--out", type=Path, default=None, help="write the table as JSON here")
    ap.add_argument("--progress", action="store_true", help="show a progress bar per value")
    argv = sys.argv[1:] if argv is None else list(argv)
    args = ap.parse_args(argv)

    if (args.values is None) == (args.grid is None):
        ap.error("give exactly one of --values and --grid")
    try:
        grid = parse_settings(args.grid, ";") if args.grid else None
        reference = ({k: v[0] for k, v in parse_settings(args.reference, ",").items()}
                     if args.reference else None)
        values = [float(v) for v in args.values.split(",") if v.strip()] if args.values else []
    except ValueError as err:
        ap.error(str(err))
    if args.values is not None and not values:
        ap.error("--values is empty")
    try:
        pairs = validation_pairs(args.split, args.preset or None, args.num_pairs, args.seed)
    except ValueError as err:
        ap.error(str(err))
    label = f"{resolve_split(args.split)}" + (f"[{args.preset}]" if args.preset else "")
    fixed = {"ckpt": args.ckpt} if args.ckpt else {}
    record: dict[str, Any] = {"estimator": args.estimator, "split": args.split,
                              "preset": args.preset, "num_pairs": len(pairs), "seed": args.seed,
                              "command": " ".join(["python", "scripts/sweep_threshold.py", *argv])}
    if grid is not None:
        rows, results = sweep_grid(args.estimator, grid, pairs, label, fixed, args.batch_size,
                                   args.progress)
        print(format_table(results))
        if reference is not None:
            best = choose_fastest(rows, reference)
        else:
            best = min(rows, key=lambda r: (-r["auc@5"], -r["auc@10"], r["ms_per_pair"]))
        chosen: Any = best["settings"]
        rule = (f"fastest with AUC@5 >= that of {reference}" if reference else "highest AUC@5")
        print(f"chosen {args.estimator} {chosen} ({rule} on {label}, {len(pairs)} pairs, "
              f"seed {args.seed})")
        record.update(grid=grid, reference=reference)
    else:
        if fixed:
            ap.error("--ckpt goes with --grid")
        rows, results = sweep(args.estimator, args.param, values, pairs, label, args.progress)
        chosen = choose(rows)
        print(format_table(results))
        print(f"chosen {args.estimator} {args.param} = {chosen:g} (highest AUC@5 on {label}, "
              f"{len(pairs)} pairs, seed {args.seed})")
        record["param"] = args.param
    if args.out is not None:
        record.update(rows=rows, chosen=chosen)
        args.out.parent.mkdir(parents=True, exist_ok=True)
        args.out.write_text(json.dumps(record, indent=2) + "\n")
        print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
