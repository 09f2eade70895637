#!/usr/bin/env python
"""Spread of the pose AUC over the random sampler's seed: every row at every seed, same pairs.

The training-seed spreads of docs/RESULTS.md keep each estimator's sampler at seed 0, but
the sampler moves AUC@5 too. This runs each row once per ``--seeds`` value on the same pairs
and prints the per-seed AUC@5 and the mean ± std (sample std) at 5/10/20°; writes JSON.

A row's seed is its own sampler's: ``seed`` of ``poselib``, and for a learned row the
``seed`` of its start (``start: poselib`` or ``guided``, rebuilt from its class with only
the seed changed). OpenCV's RANSAC and MAGSAC++ seed their sampler internally and
SupeRANSAC from ``std::random_device``, so rows without a seed are refused, as is a learned
row whose start draws nothing (``eight_point``) or is the checkpoint's own (``head``).

The pairs are read as in benchmarks/inlier_oracle.py: a match cache split (``--cache``), an
image benchmark of eval.py (``--eval``) or a synthetic benchmark (``--benchmark``).

Usage:
    python benchmarks/sampler_seeds.py --cache DIR/val --estimators poselib,learned \
        --ckpt pretrained:aliked_lightglue --seeds 0,1,2,3,4
    python benchmarks/sampler_seeds.py --cache DIR/val --estimators poselib \
        --set poselib.threshold_px=1
    python benchmarks/sampler_seeds.py --quick   # 8 synthetic pairs, PoseLib at 3 seeds
"""

from __future__ import annotations

import argparse
import inspect
import sys
from pathlib import Path

import numpy as np
import torch
from hydra.utils import get_class
from ihls import resolve_device, write_json
from inlier_oracle import add_pair_and_row_arguments, load_pairs, parse_overrides
from omegaconf import DictConfig, OmegaConf

from twoview.errors import UsageError
from twoview.estimators import LearnedEstimator
from twoview.evaluation import THRESHOLDS, evaluate
from twoview.models import STARTS
from twoview.runner import build_estimator, estimator_config


def seeded_config(name: str, cfg: DictConfig, seed: int) -> DictConfig:
    """A copy of the row's estimator config with its sampler's seed set to ``seed``.

    Raises:
        UsageError: when the row has no seedable sampler (the message says why).
    """
    out = cfg.copy()
    if "start" not in out and out.get("name") == "learned":  # e.g. learned_fast
        out.start = inspect.signature(LearnedEstimator).parameters["start"].default
    if "start" in out:
        start = out.start
        if isinstance(start, str) and start in STARTS:
            cls, label = STARTS[start], repr(start)
        elif OmegaConf.is_dict(start) and "_target_" in start:
            cls, label = get_class(start._target_), start._target_
        else:
            raise UsageError(f"{name}: cannot set the seed of start {start!r}")
        if "seed" not in inspect.signature(cls).parameters:
            raise UsageError(f"{name}: its start {label} has no sampler seed")
        if isinstance(start, str):
            out.start = {"_target_": f"{cls.__module__}.{cls.__qualname__}", "seed": seed}
        else:
            out.start.seed = seed
    elif "seed" in out:
        out.seed = seed
    else:
        raise UsageError(f"{name}: no sampler seed to set (OpenCV's RANSAC and MAGSAC++ seed "
                         "internally, SupeRANSAC from std::random_device)")
    return out


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    add_pair_and_row_arguments(ap, "poselib")
    ap.add_argument("--seeds", default="0,1,2,3,4", help="comma-separated sampler seeds")
    ap.add_argument("--quick", action="store_true", help="8 pairs, seeds 0,1,2: a smoke run")
    ap.add_argument("--out", type=Path, default=Path("benchmarks/results/sampler_seeds.json"))
    args = ap.parse_args(sys.argv[1:] if argv is None else argv)
    resolve_device(args.device, "sampler_seeds.py")
    names = [n for n in args.estimators.split(",") if n]
    try:
        seeds = [int(s) for s in ("0,1,2" if args.quick else args.seeds).split(",") if s]
    except ValueError:
        ap.error(f"--seeds {args.seeds!r}: expected comma-separated integers")
    if len(seeds) < 2:
        ap.error("--seeds: give at least two seeds, a spread needs them")
    try:
        overrides = parse_overrides(args.set, names)
        configs = {}
        for name in names:
            cfg = estimator_config(name, overrides.get(name))
            if "ckpt" in cfg:
                if args.ckpt is None:
                    ap.error(f"the {name} row needs --ckpt")
                cfg.ckpt, cfg.device = args.ckpt, args.device
            configs[name] = [seeded_config(name, cfg, s) for s in seeds]
    except (UsageError, ValueError) as err:
        ap.error(str(err))
    torch.set_num_threads(1)
    benchmark, pairs = load_pairs(args)

    rows = []
    for name, per_seed in configs.items():
        aucs = []
        for cfg in per_seed:
            res = evaluate(build_estimator(cfg), pairs, batch_size=args.batch_size,
                           progress=False, benchmark=benchmark)
            aucs.append([100 * res.auc[t] for t in THRESHOLDS])
        table = np.array(aucs)
        rows.append({"estimator": name, "seeds": seeds,
                     "auc_per_seed": {f"auc@{t}": table[:, k].tolist()
                                      for k, t in enumerate(THRESHOLDS)},
                     "mean": {f"auc@{t}": float(table[:, k].mean())
                              for k, t in enumerate(THRESHOLDS)},
                     "std": {f"auc@{t}": float(table[:, k].std(ddof=1))
                             for k, t in enumerate(THRESHOLDS)}})

    print(f"## Sampler seeds {', '.join(map(str, seeds))}: the first {len(pairs)} pairs of "
          f"{benchmark}\n")
    print("| estimator | AUC@5 per seed | " + " | ".join(f"AUC@{t}" for t in THRESHOLDS) + " |")
    print("|---|---|" + "---:|" * len(THRESHOLDS))
    for row in rows:
        per_seed = " / ".join(f"{a:.2f}" for a in row["auc_per_seed"]["auc@5"])
        cells = " | ".join(f"{row['mean'][f'auc@{t}']:.2f} ± {row['std'][f'auc@{t}']:.2f}"
                           for t in THRESHOLDS)
        print(f"| {row['estimator']} | {per_seed} | {cells} |")
    write_json(args.out, {
        "benchmark": benchmark, "num_pairs": len(pairs), "ckpt": args.ckpt,
        "overrides": overrides, "rows": rows,
        "command": " ".join(["python", "benchmarks/sampler_seeds.py",
                             *(sys.argv[1:] if argv is None else argv)])})
    return 0


if __name__ == "__main__":
    sys.exit(main())
