#!/usr/bin/env python
"""Accuracy and speed of the estimators on the same benchmark pairs, in one run.

Rows: the learned head with its test-time defaults (conf/estimator/learned.yaml) run on
batches and one pair at a time, the learned head under other estimator configs
(``--variant NAME``, repeatable, batched; by default the speed preset
conf/estimator/learned_fast.yaml), and
the classic estimators (``--estimators``, built from their conf/estimator configs, one pair
at a time). Every row is built from its config, as eval.py builds it. The pairs are the
first ``--num-pairs`` of ``--benchmark`` (the pairs ``final_eval`` and ``eval.py`` use). All
rows run on each chunk of ``--batch-size`` pairs in turn, so load changes on a shared machine
hit every row alike. Prints the table, the ratios of the learned head's ms/pair to
magsac_px's and poselib's, and how far the batched poses are from the one-at-a-time ones;
writes it all as JSON.

Usage:
    python benchmarks/estimators.py --ckpt outputs/train/<run>/checkpoints/best.ckpt
    python benchmarks/estimators.py --quick   # 8 pairs, a tiny random head: a smoke run
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np
import torch
from ihls import resolve_device, write_json
from omegaconf import OmegaConf

from twoview.data import SyntheticTwoView
from twoview.estimators import Estimator, build
from twoview.evaluation import BenchmarkResult, evaluate_interleaved, format_table
from twoview.models import (
    INIT_CHANNELS,
    REF_CHANNELS,
    GeometryHead,
    GuidedStart,
    IHLSSolver,
    WeightNet,
)
from twoview.runner import build_estimator, estimator_config

ROOT = Path(__file__).resolve().parents[1]


def tiny_head() -> GeometryHead:
    """A small randomly initialised head with a guided start (quick mode only)."""
    torch.manual_seed(0)
    return GeometryHead(WeightNet(INIT_CHANNELS, (8,)), WeightNet(REF_CHANNELS, (8,)),
                        IHLSSolver(max_iters=10), iterations=1,
                        start=GuidedStart(eval_num_hypotheses=64, score_points=64))


def learned(args: argparse.Namespace, config: str) -> Estimator:
    """The learned estimator of conf/estimator/<config>.yaml with this run's head."""
    cfg = estimator_config(config)
    if cfg.get("name") != "learned":
        raise ValueError(f"--variant {config}: conf/estimator/{config}.yaml is not a learned "
                         "estimator config")
    knobs = {k: v for k, v in OmegaConf.to_container(cfg).items()
             if k not in ("_target_", "name", "ckpt")}
    if args.quick and args.ckpt is None:
        return build("learned", head=tiny_head().to(args.device), **knobs)
    return build("learned", ckpt=args.ckpt, device=args.device, **knobs)


def variant_row(config: str) -> str:
    """The table name of a variant row."""
    return f"{config} (batched)"


def max_error_gap(a: BenchmarkResult, b: BenchmarkResult) -> float:
    """Largest |difference| of err_R or err_t (deg) between two runs on the same pairs,
    over the pairs where both are finite."""
    ea = np.array([[p["err_R"], p["err_t"]] for p in a.per_pair])
    eb = np.array([[p["err_R"], p["err_t"]] for p in b.per_pair])
    both = np.isfinite(ea) & np.isfinite(eb)
    return float(np.abs(ea - eb)[both].max()) if both.any() else 0.0


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--benchmark", default="synthetic_hard")
    ap.add_argument("--num-pairs", type=int, default=200)
    ap.add_argument("--ckpt", default=None, help="learned head checkpoint (no learned rows "
                    "without it, except in --quick mode, which uses a tiny random head)")
    ap.add_argument("--device", default="cpu", help="device of the learned head (cpu, cuda)")
    ap.add_argument("--batch-size", type=int, default=32)
    ap.add_argument("--estimators", default="magsac_px,poselib,ransac",
                    help="comma-separated classic estimators (their conf/estimator configs)")
    ap.add_argument("--variant", action="append", default=None,
                    help="another learned estimator config, conf/estimator/NAME.yaml, as an "
                         "extra row (repeatable; default: learned_fast; '' alone: none)")
    ap.add_argument("--quick", action="store_true", help="8 pairs: a smoke run")
    ap.add_argument("--out", type=Path, default=Path("benchmarks/results/estimators.json"))
    args = ap.parse_args(sys.argv[1:] if argv is None else argv)
    device = resolve_device(args.device, "estimators.py")
    variants = [v for v in (args.variant if args.variant is not None else ["learned_fast"]) if v]
    torch.set_num_threads(1)
    n = 8 if args.quick else args.num_pairs
    dataset = SyntheticTwoView(args.benchmark, seed=0)
    pairs = [dataset[i] for i in range(min(n, len(dataset)))]

    rows: list[tuple[str, Estimator, int]] = []
    if args.ckpt is not None or args.quick:
        rows += [("learned (batched)", learned(args, "learned"), args.batch_size),
                 ("learned (1 at a time)", learned(args, "learned"), 1)]
        for name in variants:
            rows.append((variant_row(name), learned(args, name), args.batch_size))
    else:
        print("no --ckpt: skipping the learned rows (this script trains nothing)")
    for name in filter(None, args.estimators.split(",")):
        rows.append((name, build_estimator(estimator_config(name)), 1))
    results = evaluate_interleaved(rows, pairs, chunk=args.batch_size, progress=False,
                                   benchmark=args.benchmark)

    print(f"## Estimators on the first {len(pairs)} pairs of {args.benchmark} "
          f"(variants: {variants or '-'}; "
          f"device {device})\n")
    print(format_table(results, markdown=True))
    ms = {r.estimator: r.ms_per_pair for r in results}
    ratios = {}
    for row in ("learned (batched)", *map(variant_row, variants)):
        for ref in ("magsac_px", "poselib"):
            if row in ms and ref in ms:
                ratios[f"{row} / {ref}"] = ms[row] / ms[ref]
    if "learned (batched)" in ms:
        gap = max_error_gap(results[0], results[1])
        print(f"\nbatched vs one at a time: max |pose error difference| {gap:.2e} deg")
    for key, value in ratios.items():
        print(f"ms/pair {key}: {value:.3f}")
    record = {"benchmark": args.benchmark, "num_pairs": len(pairs), "device": args.device,
              "batch_size": args.batch_size, "variants": variants,
              "ckpt": args.ckpt, "command": " ".join(["python", "benchmarks/estimators.py",
                                                      *(sys.argv[1:] if argv is None else argv)]),
              "rows": [{**r.to_json_dict(), "ms_per_pair": r.ms_per_pair,
                        "per_pair": None} for r in results],
              "ratios": ratios}
    if "learned (batched)" in ms:
        record["batched_vs_single_max_gap_deg"] = max_error_gap(results[0], results[1])
    write_json(args.out, record)
    return 0


if __name__ == "__main__":
    sys.exit(main())
