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

Usage:
    python scripts/sweep_threshold.py --estimator poselib --values 0.5,1,1.5,2,3 \
        --split val --preset synthetic_hard --num-pairs 200 --out conf/protocol/poselib.json
"""

from __future__ import annotations

import argparse
import dataclasses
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
from twoview.evaluation import BenchmarkResult, evaluate, format_table
from twoview.metrics import pose_auc

CONF = Path(__file__).resolve().parents[1] / "conf"
TEST_SPLITS = ("synthetic_easy", "synthetic_hard", "synthetic_extreme")
"""Benchmark splits: never swept on."""
RULE = "highest AUC@5, then highest AUC@10, then the smallest value"


def estimator_configs() -> list[str]:
    """Names of the estimator configs, conf/estimator/*.yaml."""
    return sorted(p.stem for p in (CONF / "estimator").glob("*.yaml"))


def build_from_config(name: str, param: str, value: float, ckpt: str | None = None) -> Estimator:
    """``conf/estimator/<name>.yaml`` with ``param`` set to ``value`` (``${ckpt}`` = ckpt).

    Raises:
        ValueError: when the config has no ``param`` (a typo would sweep nothing).
    """
    cfg = OmegaConf.load(CONF / "estimator" / f"{name}.yaml")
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


def sweep(estimator: str, param: str, values: list[float], pairs: list[dict],
          benchmark: str, progress: bool = False, ckpt: str | None = None,
          resamples: int = 1000) -> tuple[list[dict], list[BenchmarkResult]]:
    """Evaluate ``conf/estimator/<estimator>.yaml`` with ``param = v`` on ``pairs`` per value."""
    rows, results = [], []
    for v in values:
        res = evaluate(build_from_config(estimator, param, v, ckpt), pairs, progress=progress,
                       benchmark=f"{benchmark} {param}={v:g}")
        auc = res.auc
        rows.append({"value": v, "auc@5": 100 * auc[5], "auc@10": 100 * auc[10],
                     "auc@20": 100 * auc[20], "median_error": res.median_error,
                     "failures": res.failures, "ms_per_pair": res.ms_per_pair})
        results.append(res)
    if resamples > 0:
        std, win = bootstrap(values, np.stack([r.errors for r in results]), resamples)
        for row, s, w in zip(rows, std, win):
            row["auc@5_std"], row["win_rate"] = float(s), float(w)
    return rows, results


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--estimator", required=True, choices=estimator_configs(),
                    help="an estimator config, conf/estimator/<name>.yaml")
    ap.add_argument("--param", default="threshold_px", help="config key to sweep")
    ap.add_argument("--values", required=True, help="comma-separated values, e.g. 0.5,1,2")
    ap.add_argument("--split", default="val", help="validation stream (never a test split)")
    ap.add_argument("--preset", default="synthetic_hard",
                    help="take the generation settings of this split ('' for none)")
    ap.add_argument("--num-pairs", type=int, default=200)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--ckpt", default=None, help="checkpoint for a learned estimator's config")
    ap.add_argument("--bootstrap", type=int, default=1000,
                    help="bootstrap resamples of the pairs (0: none)")
    ap.add_argument("--out", type=Path, default=None, help="write the table as JSON here")
    ap.add_argument("--progress", action="store_true", help="show a progress bar per value")
    argv = sys.argv[1:] if argv is None else list(argv)
    args = ap.parse_args(argv)

    values = [float(v) for v in args.values.split(",") if v.strip()]
    if not values:
        ap.error("--values is empty")
    if len(set(values)) != len(values):
        ap.error("--values repeats a value")
    try:
        pairs = validation_pairs(args.split, args.preset or None, args.num_pairs, args.seed)
        label = f"{resolve_split(args.split)}" + (f"[{args.preset}]" if args.preset else "")
        rows, results = sweep(args.estimator, args.param, values, pairs, label, args.progress,
                              args.ckpt, args.bootstrap)
    except ValueError as err:
        ap.error(str(err))
    chosen = choose(rows)
    print(format_table(results))
    if args.bootstrap > 0:
        print("bootstrap over pairs: " + ", ".join(
            f"{r['value']:g}: AUC@5 {r['auc@5']:.1f} ± {r['auc@5_std']:.1f}, "
            f"wins {100 * r['win_rate']:.0f}%" for r in rows))
    print(f"chosen {args.estimator} {args.param} = {chosen:g} ({RULE}; {label}, "
          f"{len(pairs)} pairs, seed {args.seed})")
    if args.out is not None:
        record = {"estimator": args.estimator, "param": args.param, "split": args.split,
                  "preset": args.preset, "num_pairs": len(pairs), "seed": args.seed,
                  "command": " ".join(["python", "scripts/sweep_threshold.py", *argv]),
                  "rule": RULE, "bootstrap": args.bootstrap, "rows": rows, "chosen": chosen}
        args.out.parent.mkdir(parents=True, exist_ok=True)
        args.out.write_text(json.dumps(record, indent=2) + "\n")
        print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
