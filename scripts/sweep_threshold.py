#!/usr/bin/env python
"""Sweep one estimator parameter (by default ``threshold_px``) on the synthetic validation stream.

The estimator is built from its config, ``conf/estimator/<name>.yaml``, with only the swept
parameter overridden, so every other setting is the one the benchmarks use. Each value is
evaluated on the same pairs, drawn from the ``val`` stream (its own seed stream, disjoint
from every benchmark's) with the generation settings of a benchmark preset
(``--preset synthetic_hard``: that split's outlier ratio and outlier mix, not its pairs).

Choice rule: the value with the highest AUC@5; ties go to the higher AUC@10, then to the
smaller value. Test splits are refused: a default chosen here must never have seen a
benchmark pair. To show how much of a difference is noise, each value also gets a paired
bootstrap over the pairs (the same resampled pairs for every value): the standard deviation
of its AUC@5 and its ``win_rate``, the fraction of resamples in which the rule picks it.

``--out`` writes the table as JSON; the committed records live in ``conf/protocol/`` and a
test checks that each config's value equals its record's ``chosen``.

A trained estimator takes ``--ckpt``; ``--grid "a=1,2;b=3,4"`` sweeps every combination of
several constructor arguments (a list value is written ``[x+y]``, ``[]`` for an empty one;
a speed/accuracy curve: the table has ms/pair), and with
``--reference "a=2,b=4"`` the choice is the fastest combination whose AUC@5 is at least the
reference's (the current default's) instead of the most accurate one; ``--reference 86.5``
gives that AUC@5 as a number, for a reference that is no combination of the grid (e.g. the
previous version's pipeline, measured on the same pairs and checkpoints).

Usage:
    python scripts/sweep_threshold.py --estimator poselib --values 0.5,1,1.5,2,3 \
        --split val --preset synthetic_hard --num-pairs 200 --out conf/protocol/poselib.json
    python scripts/sweep_threshold.py --estimator learned --ckpt best.ckpt --batch-size 32 \
        --grid "start=head,poselib;schedule=[pose+pose],[ihls+pose+pose]" --tolerance 0.25
"""

from __future__ import annotations

import argparse
import dataclasses
import itertools
import json
import sys
from pathlib import Path
from typing import Any

import numpy as np
from hydra.utils import instantiate
from omegaconf import OmegaConf

from twoview.data import SPLITS, SyntheticTwoView
from twoview.data.synthetic_config import resolve_split
from twoview.estimators import Estimator
from twoview.evaluation import BenchmarkResult, evaluate, evaluate_interleaved, format_table
from twoview.metrics import pose_auc

CONF = Path(__file__).resolve().parents[1] / "conf"
TEST_SPLITS = ("synthetic_easy", "synthetic_hard", "synthetic_extreme")
"""Benchmark splits: never swept on."""
RULE = "highest AUC@5, then highest AUC@10, then the smallest value"


def estimator_configs() -> list[str]:
    """Names of the estimator configs, conf/estimator/*.yaml."""
    return sorted(p.stem for p in (CONF / "estimator").glob("*.yaml"))


def build_from_config(name: str, overrides: dict[str, Any],
                      ckpt: str | None = None) -> Estimator:
    """``conf/estimator/<name>.yaml`` with the ``overrides`` keys set (``${ckpt}`` = ckpt).

    Raises:
        ValueError: when the config lacks an overridden key (a typo would sweep nothing).
    """
    cfg = OmegaConf.load(CONF / "estimator" / f"{name}.yaml")
    for param, value in overrides.items():
        if param not in cfg:
            raise ValueError(f"conf/estimator/{name}.yaml has no parameter {param!r}; "
                             f"it has {', '.join(k for k in cfg if k != '_target_')}")
        cfg[param] = value
    root = OmegaConf.create({"ckpt": ckpt, "estimator": cfg})
    return instantiate(root.estimator)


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


def bootstrap(values: list[float], errors: np.ndarray, resamples: int = 1000,
              seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """Paired bootstrap over pairs of each value's AUC@5 (%) and of the rule's choice.

    Args:
        values: the V swept values.
        errors: (V, N) pose errors in degrees (inf = failure), the same N pairs per value.
        resamples: bootstrap resamples of the N pairs (drawn with replacement).
        seed: seed of the resampling.

    Returns:
        (V,) standard deviation of AUC@5 in %, and (V,) win rate: the fraction of resamples
        in which :func:`choose` picks the value.
    """
    if errors.ndim != 2 or errors.shape[0] != len(values) or errors.shape[1] == 0:
        raise ValueError(f"errors must be (V={len(values)}, N>0), got {errors.shape}")
    rng = np.random.default_rng(seed)
    n = errors.shape[1]
    auc5 = np.empty((resamples, len(values)))
    wins = np.zeros(len(values))
    for b in range(resamples):
        idx = rng.integers(0, n, n)
        rows = []
        for v, (value, err) in enumerate(zip(values, errors[:, idx])):
            auc = pose_auc(err, (5, 10))
            auc5[b, v] = 100 * auc[5]
            rows.append({"value": value, "auc@5": auc[5], "auc@10": auc[10]})
        wins[values.index(choose(rows))] += 1
    return auc5.std(axis=0, ddof=1), wins / resamples


def choose_fastest(rows: list[dict[str, Any]],
                   reference: dict[str, Any] | float | None = None,
                   tolerance: float = 0.0) -> dict[str, Any]:
    """The fastest row whose AUC@5 is at least the bar minus ``tolerance`` (AUC@5 points).

    The bar is the AUC@5 of the row with the ``reference`` settings, ``reference`` itself
    when it is a number, or the best row's.

    Raises:
        ValueError: when no row has the reference settings, or none reaches the bar.
    """
    if reference is None:
        bar = max(r["auc@5"] for r in rows)
    elif isinstance(reference, (int, float)):
        bar = float(reference)
    else:
        ref = [r for r in rows if r["settings"] == reference]
        if not ref:
            raise ValueError(f"--reference {reference} is not one of the swept combinations")
        bar = ref[0]["auc@5"]
    good = [r for r in rows if r["auc@5"] >= bar - tolerance]
    if not good:
        raise ValueError(f"no combination reaches AUC@5 {bar - tolerance:.2f}")
    return min(good, key=lambda r: (r["ms_per_pair"], -r["auc@5"]))


def parse_value(text: str) -> int | float | str | list[str]:
    """'3' -> 3, '0.5' -> 0.5, 'poselib' -> 'poselib', '[ihls+pose]' -> ['ihls', 'pose'],
    '[]' -> [] (a list-valued knob such as the learned estimator's schedule)."""
    text = text.strip()
    if text.startswith("[") and text.endswith("]"):
        return [part.strip() for part in text[1:-1].split("+") if part.strip()]
    try:
        value = float(text)
    except ValueError:
        return text
    return int(value) if value.is_integer() and "." not in text else value


def parse_reference(text: str | None) -> dict[str, Any] | float | None:
    """--reference: '86.5' -> 86.5 (an AUC@5), 'a=1,b=3' -> {'a': 1, 'b': 3}, None -> None."""
    if not text:
        return None
    try:
        return float(text)
    except ValueError:
        return {k: v[0] for k, v in parse_settings(text, ",").items()}


def parse_settings(text: str, sep: str) -> dict[str, list[int | float | str]]:
    """'a=1,2;b=3' (sep ';') -> {'a': [1, 2], 'b': [3]}."""
    out: dict[str, list[int | float | str]] = {}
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
          benchmark: str, progress: bool = False, ckpt: str | None = None,
          resamples: int = 1000, batch_size: int = 1) -> tuple[list[dict], list[BenchmarkResult]]:
    """Evaluate ``conf/estimator/<estimator>.yaml`` with ``param = v`` on ``pairs`` per value."""
    rows, results = [], []
    for v in values:
        res = evaluate(build_from_config(estimator, {param: v}, ckpt), pairs,
                       progress=progress, batch_size=batch_size,
                       benchmark=f"{benchmark} {param}={v:g}")
        rows.append(_row(res, value=v))
        results.append(res)
    if resamples > 0:
        std, win = bootstrap(values, np.stack([r.errors for r in results]), resamples)
        for row, s, w in zip(rows, std, win):
            row["auc@5_std"], row["win_rate"] = float(s), float(w)
    return rows, results


def sweep_grid(estimator: str, grid: dict[str, list[Any]], pairs: list[dict], benchmark: str,
               ckpt: str | None = None, batch_size: int = 1,
               progress: bool = False) -> tuple[list[dict], list[BenchmarkResult]]:
    """Evaluate ``conf/estimator/<estimator>.yaml`` with each combination of ``grid`` set,
    ``batch_size`` pairs per call, the combinations interleaved chunk by chunk (so the
    machine's load hits each alike and their ms/pair compare)."""
    names = list(grid)
    combos = [dict(zip(names, combo, strict=True))
              for combo in itertools.product(*(grid[k] for k in names))]
    labels = [" ".join(f"{k}={v}" for k, v in c.items()) for c in combos]
    rows_in = [(f"{benchmark} {label}", build_from_config(estimator, c, ckpt), batch_size)
               for label, c in zip(labels, combos, strict=True)]
    results = evaluate_interleaved(rows_in, pairs, chunk=batch_size, progress=progress,
                                   benchmark=benchmark)
    rows = []
    for label, settings, res in zip(labels, combos, results, strict=True):
        res.benchmark, res.estimator = res.estimator, estimator
        rows.append(_row(res, settings=settings))
        print(f"{label}: AUC@5 {rows[-1]['auc@5']:.2f}, {rows[-1]['ms_per_pair']:.1f} ms/pair",
              flush=True)
    return rows, results


def mean_over_checkpoints(per_ckpt: list[list[dict[str, Any]]]) -> list[dict[str, Any]]:
    """One row per combination: each metric's mean over the checkpoints' rows (the same
    combinations, in the same order), and ``auc@5_by_checkpoint``, its AUC@5 per checkpoint.
    One checkpoint: its rows unchanged."""
    if len(per_ckpt) == 1:
        return per_ckpt[0]
    rows = []
    for same in zip(*per_ckpt, strict=True):
        row: dict[str, Any] = {"settings": same[0]["settings"]}
        for key in ("auc@5", "auc@10", "auc@20", "median_error", "failures", "ms_per_pair"):
            row[key] = float(np.mean([r[key] for r in same]))
        row["auc@5_by_checkpoint"] = [r["auc@5"] for r in same]
        rows.append(row)
    return rows


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--estimator", required=True, choices=estimator_configs(),
                    help="an estimator config, conf/estimator/<name>.yaml")
    ap.add_argument("--param", default="threshold_px", help="config key to sweep")
    ap.add_argument("--values", default=None, help="comma-separated values, e.g. 0.5,1,2")
    ap.add_argument("--grid", default=None,
                    help="several config keys, every combination: 'a=1,2;b=3,4' (not with "
                         "--values)")
    ap.add_argument("--reference", default=None,
                    help="with --grid: 'a=1,b=3'; choose the fastest combination at least as "
                         "accurate (AUC@5) as this one; or an AUC@5 (a number) measured "
                         "outside the grid")
    ap.add_argument("--tolerance", type=float, default=None,
                    help="with --grid: choose the fastest combination within this many AUC@5 "
                         "points of the best one (or of --reference)")
    ap.add_argument("--batch-size", type=int, default=1, help="pairs per estimate_batch call")
    ap.add_argument("--split", default="val", help="validation stream (never a test split)")
    ap.add_argument("--preset", default="synthetic_hard",
                    help="take the generation settings of this split ('' for none)")
    ap.add_argument("--num-pairs", type=int, default=200)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--ckpt", action="append", default=None,
                    help="checkpoint for a learned estimator's config; with --grid it may be "
                         "repeated (e.g. one per training seed): each combination is scored "
                         "by its mean AUC over the checkpoints")
    ap.add_argument("--bootstrap", type=int, default=1000,
                    help="bootstrap resamples of the pairs (0: none)")
    ap.add_argument("--out", type=Path, default=None, help="write the table as JSON here")
    ap.add_argument("--progress", action="store_true", help="show a progress bar per value")
    argv = sys.argv[1:] if argv is None else list(argv)
    args = ap.parse_args(argv)

    if (args.values is None) == (args.grid is None):
        ap.error("give exactly one of --values and --grid")
    try:
        grid = parse_settings(args.grid, ";") if args.grid else None
        reference = parse_reference(args.reference)
        values = [float(v) for v in args.values.split(",") if v.strip()] if args.values else []
    except ValueError as err:
        ap.error(str(err))
    if args.values is not None and not values:
        ap.error("--values is empty")
    if len(set(values)) != len(values):
        ap.error("--values repeats a value")
    try:
        pairs = validation_pairs(args.split, args.preset or None, args.num_pairs, args.seed)
        label = f"{resolve_split(args.split)}" + (f"[{args.preset}]" if args.preset else "")
        ckpts = args.ckpt or [None]
        if grid is not None:
            per_ckpt = [sweep_grid(args.estimator, grid, pairs, label, ckpt, args.batch_size,
                                   args.progress) for ckpt in ckpts]
            rows = mean_over_checkpoints([rows for rows, _ in per_ckpt])
            for row in rows if len(ckpts) > 1 else []:
                each = ", ".join(f"{a:.2f}" for a in row["auc@5_by_checkpoint"])
                print(f"mean of {len(ckpts)} checkpoints, {row['settings']}: AUC@5 "
                      f"{row['auc@5']:.2f} ({each}), {row['ms_per_pair']:.1f} ms/pair",
                      flush=True)
            results = [res for _, seed_results in per_ckpt for res in seed_results]
        elif len(ckpts) > 1:
            ap.error("several --ckpt need --grid")
        else:
            rows, results = sweep(args.estimator, args.param, values, pairs, label,
                                  args.progress, ckpts[0], args.bootstrap, args.batch_size)
    except ValueError as err:
        ap.error(str(err))
    record: dict[str, Any] = {"estimator": args.estimator, "split": args.split,
                              "preset": args.preset, "num_pairs": len(pairs), "seed": args.seed,
                              "command": " ".join(["python", "scripts/sweep_threshold.py", *argv])}
    if grid is not None:
        if reference is not None or args.tolerance is not None:
            best = choose_fastest(rows, reference, args.tolerance or 0.0)
            rule = (f"fastest with AUC@5 >= that of {reference or 'the best'}"
                    + (f" - {args.tolerance:g}" if args.tolerance else ""))
        else:
            best = min(rows, key=lambda r: (-r["auc@5"], -r["auc@10"], r["ms_per_pair"]))
            rule = "highest AUC@5"
        chosen: Any = best["settings"]
        print(format_table(results))
        print(f"chosen {args.estimator} {chosen} ({rule}; {label}, {len(pairs)} pairs, "
              f"seed {args.seed})")
        record.update(grid=grid, reference=reference, tolerance=args.tolerance,
                      checkpoints=len(ckpts))
    else:
        chosen = choose(rows)
        rule = RULE
        print(format_table(results))
        if args.bootstrap > 0:
            print("bootstrap over pairs: " + ", ".join(
                f"{r['value']:g}: AUC@5 {r['auc@5']:.1f} ± {r['auc@5_std']:.1f}, "
                f"wins {100 * r['win_rate']:.0f}%" for r in rows))
        print(f"chosen {args.estimator} {args.param} = {chosen:g} ({RULE}; {label}, "
              f"{len(pairs)} pairs, seed {args.seed})")
        record.update(param=args.param, bootstrap=args.bootstrap)
    if args.out is not None:
        record.update(rule=rule, rows=rows, chosen=chosen)
        args.out.parent.mkdir(parents=True, exist_ok=True)
        args.out.write_text(json.dumps(record, indent=2) + "\n")
        print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
