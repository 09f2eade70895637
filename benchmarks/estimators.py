#!/usr/bin/env python
"""Accuracy and speed of the estimators on the same benchmark pairs, in one run.

Rows: the learned head with its test-time defaults (conf/estimator/learned.yaml) run on
batches and one pair at a time, the learned head with other test-time settings
(``--variant``, repeatable, batched; by default the speed preset of
conf/protocol/learned_fast.json), and
the classic estimators (``--estimators``, built from their conf/estimator configs, one pair
at a time). Every row is built from its config, as eval.py builds it. The pairs are the
first ``--num-pairs`` of ``--benchmark`` (the pairs ``final_eval`` and ``eval.py`` use). All
rows run on each chunk of ``--batch-size`` pairs in turn, so load changes on a shared machine
hit every row alike. Prints the table, the ratios of the learned head's ms/pair to
magsac_px's and poselib's, and how far the batched poses are from the one-at-a-time ones;
writes it all as JSON.

Usage:
    python benchmarks/estimators.py --ckpt outputs/train/<run>/checkpoints/last.ckpt
    python benchmarks/estimators.py --quick   # 8 pairs, a tiny random head: a smoke run
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path
from typing import Any

import numpy as np
import torch
from ihls import resolve_device, write_json
from omegaconf import OmegaConf

from twoview.data import SyntheticTwoView
from twoview.estimators import Estimator, build
from twoview.evaluation import BenchmarkResult, evaluate, format_table
from twoview.models import (
    INIT_CHANNELS,
    REF_CHANNELS,
    GeometryHead,
    GuidedHypothesisInit,
    IHLSSolver,
    WeightNet,
)
from twoview.runner import build_estimator, estimator_config

ROOT = Path(__file__).resolve().parents[1]
CONF = ROOT / "conf" / "estimator"
FAST_RECORD = ROOT / "conf" / "protocol" / "learned_fast.json"
"""The speed preset: the fastest validation setting at least as accurate as the defaults
before ``start_min_weight``; its ``chosen`` knobs, and the ``fixed`` ones of knobs added after
that sweep, are the default ``--variant``."""


def configured_knobs() -> dict[str, Any]:
    """The non-null test-time knobs of conf/estimator/learned.yaml."""
    cfg = OmegaConf.load(CONF / "learned.yaml")
    return {k: cfg[k] for k in cfg if k not in ("_target_", "name", "ckpt")
            and cfg.get(k) is not None}


def fast_preset() -> str:
    """The speed preset's knobs that differ from learned.yaml, as 'a=1,b=2'."""
    record = json.loads(FAST_RECORD.read_text())
    chosen = {**record["chosen"], **record.get("fixed", {})}
    knobs = configured_knobs()
    return ",".join(f"{k}={v}" for k, v in chosen.items() if knobs.get(k) != v)


def variant_row(knobs: str) -> str:
    """The table name of a variant row."""
    return f"learned {knobs} (batched)"


def parse_knobs(text: str) -> dict[str, Any]:
    """'a=1,b=head' -> {'a': 1, 'b': 'head'}; the names must be keys of learned.yaml."""
    known = [k for k in OmegaConf.load(CONF / "learned.yaml") if k not in ("_target_", "name")]
    out: dict[str, Any] = {}
    for part in filter(None, (p.strip() for p in text.split(","))):
        name, _, value = part.partition("=")
        if name not in known:
            raise ValueError(f"unknown learned knob {name!r}; choose from {', '.join(known)}")
        try:
            number = float(value)
            out[name] = int(number) if number.is_integer() and "." not in value else number
        except ValueError:
            out[name] = value
    return out


def tiny_head() -> GeometryHead:
    """A small randomly initialised head with a guided start (quick mode only)."""
    torch.manual_seed(0)
    return GeometryHead(WeightNet(INIT_CHANNELS, (8,)), WeightNet(REF_CHANNELS, (8,)),
                        IHLSSolver(max_iters=10), iterations=1,
                        init=GuidedHypothesisInit(eval_num_hypotheses=64, score_points=64))


def learned(args: argparse.Namespace, knobs: dict[str, Any]) -> Estimator:
    if args.quick and args.ckpt is None:
        return build("learned", head=tiny_head(), device=args.device, **knobs)
    return build("learned", ckpt=args.ckpt, device=args.device, **knobs)


def run_rows(rows: list[tuple[str, Estimator, int]], pairs: list[dict], chunk: int,
             benchmark: str) -> list[BenchmarkResult]:
    """Each row on every chunk of ``chunk`` pairs in turn; (label, estimator, batch size)."""
    results = [BenchmarkResult(benchmark=benchmark, estimator=label, settings=est.settings())
               for label, est, _ in rows]
    for start in range(0, len(pairs), chunk):
        part = pairs[start:start + chunk]
        for (_label, est, bs), res in zip(rows, results, strict=True):
            out = evaluate(est, part, batch_size=bs, progress=False, benchmark=benchmark)
            res.per_pair.extend({**p, "id": str(start + i)} for i, p in enumerate(out.per_pair))
    return results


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
                    help="learned knobs 'a=1,b=2' of an extra learned row (repeatable; default: "
                         "the speed preset; '' alone: no extra row)")
    ap.add_argument("--quick", action="store_true", help="8 pairs: a smoke run")
    ap.add_argument("--out", type=Path, default=Path("benchmarks/results/estimators.json"))
    args = ap.parse_args(sys.argv[1:] if argv is None else argv)
    device = resolve_device(args.device, "estimators.py")
    variants = [v for v in (args.variant if args.variant is not None else [fast_preset()]) if v]
    torch.set_num_threads(1)
    n = 8 if args.quick else args.num_pairs
    dataset = SyntheticTwoView(args.benchmark, seed=0)
    pairs = [dataset[i] for i in range(min(n, len(dataset)))]

    knobs = configured_knobs()
    rows: list[tuple[str, Estimator, int]] = []
    if args.ckpt is not None or args.quick:
        rows += [("learned (batched)", learned(args, knobs), args.batch_size),
                 ("learned (1 at a time)", learned(args, knobs), 1)]
        for text in variants:
            rows.append((variant_row(text), learned(args, {**knobs, **parse_knobs(text)}),
                         args.batch_size))
    else:
        print("no --ckpt: skipping the learned rows (this script trains nothing)")
    for name in filter(None, args.estimators.split(",")):
        rows.append((name, build_estimator(estimator_config(name)), 1))
    results = run_rows(rows, pairs, args.batch_size, args.benchmark)

    print(f"## Estimators on the first {len(pairs)} pairs of {args.benchmark} "
          f"(learned knobs {knobs or 'of the checkpoint'}, variants: {variants or '-'}; "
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
              "batch_size": args.batch_size, "learned_knobs": knobs, "variants": variants,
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
