"""Results over training seeds: mean ± std of the runs that differ only in ``seed``.

A multirun such as ``python train.py -m seed=0,1,2`` evaluates every estimator once per
seed. :func:`aggregate_seeds` groups the records of one benchmark by estimator and ablation
values (:data:`~twoview.report.records.ABLATION_VARS`), one record per seed, and gives each
group the mean and the sample standard deviation (ddof = 1) of its AUCs over the seeds.
Deterministic classic estimators get a spread of 0.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import yaml

from twoview.report.records import ABLATION_VARS, CATEGORIES, Record, format_value
from twoview.report.tables import markdown_block

__all__ = ["SeedRow", "aggregate_seeds", "format_seeds", "mean_std", "run_seed"]

_ORDER = [name for names in CATEGORIES.values() for name in names]


def run_seed(run_dir: Path | None) -> int | None:
    """The ``seed`` of a run: ``.hydra/overrides.yaml``, else its resolved config (None:
    no run directory or no seed)."""
    if run_dir is None:
        return None
    overrides = run_dir / ".hydra" / "overrides.yaml"
    if overrides.exists():
        for item in yaml.safe_load(overrides.read_text()) or []:
            key, sep, value = str(item).lstrip("+~").partition("=")
            if sep and key == "seed":
                return int(value)
    for cfg_path in (run_dir / "config_resolved.yaml", run_dir / ".hydra" / "config.yaml"):
        if cfg_path.exists():
            seed = (yaml.safe_load(cfg_path.read_text()) or {}).get("seed")
            return None if seed is None else int(seed)
    return None


def mean_std(values: Sequence[float], spec: str = ".1f") -> str:
    """``"81.2 ± 0.9"``: mean and sample std (ddof = 1); the bare value for one value."""
    if not values:
        raise ValueError("mean_std: no values")
    mean = float(np.mean(values))
    if len(values) == 1:
        return format(mean, spec)
    return f"{format(mean, spec)} ± {format(float(np.std(values, ddof=1)), spec)}"


@dataclass
class SeedRow:
    """One estimator (at one ablation point) on one benchmark, over seeds.

    Attributes:
        benchmark: benchmark name.
        label: estimator name, with the ablation values that tell it apart.
        category: table category (classic, learned, other).
        seeds: the seeds, in increasing order (None: a run without a seed).
        records: one record per seed, in the order of ``seeds``.
    """

    benchmark: str
    label: str
    category: str
    seeds: list[int | None]
    records: list[Record]

    def auc(self, threshold: int) -> list[float]:
        """AUC@threshold (%) of each seed."""
        return [r.auc[threshold] for r in self.records]

    def cells(self) -> list[str]:
        """Seeds, AUC@5/10/20 as mean ± std, failures and ms/pair (means)."""
        ms = [r.ms_per_pair for r in self.records if math.isfinite(r.ms_per_pair)]
        return [",".join("-" if s is None else str(s) for s in self.seeds),
                *(mean_std(self.auc(t)) for t in (5, 10, 20)),
                f"{np.mean([r.failures for r in self.records]):g}",
                f"{np.mean(ms):.1f}" if ms else "nan"]


def _point(rec: Record) -> tuple:
    return tuple(format_value(k, rec.variables.get(k)) for k in ABLATION_VARS)


def aggregate_seeds(records: Sequence[Record]) -> dict[str, list[SeedRow]]:
    """Group records by benchmark, estimator and ablation point; one record per seed.

    Args:
        records: as returned by :func:`twoview.report.records.collect` (each with its
            ``run_dir``, from which the seed is read).

    Returns:
        ``{benchmark: rows}``, benchmarks in order of first appearance, rows classic first.
        A second record with a seed already in its group (a rerun) is dropped.
    """
    groups: dict[str, dict[tuple, dict[Any, Record]]] = {}
    for rec in records:
        point = (rec.estimator, _point(rec))
        by_seed = groups.setdefault(rec.benchmark, {}).setdefault(point, {})
        by_seed.setdefault(run_seed(rec.run_dir), rec)
    out: dict[str, list[SeedRow]] = {}
    for bench, points in groups.items():
        rows = []
        for (name, _), by_seed in points.items():
            same = [p for (n, p) in points if n == name]
            keys = [k for i, k in enumerate(ABLATION_VARS) if len({p[i] for p in same}) > 1]
            first = next(iter(by_seed.values()))
            parts = [f"{ABLATION_VARS[k]}={format_value(k, first.variables.get(k))}"
                     for k in keys]
            seeds = sorted(by_seed, key=lambda s: (s is None, s or 0))
            rows.append(SeedRow(bench, f"{name} ({', '.join(parts)})" if parts else name,
                                first.category, seeds, [by_seed[s] for s in seeds]))
        rows.sort(key=lambda r: _ORDER.index(r.records[0].estimator)
                  if r.records[0].estimator in _ORDER else len(_ORDER))
        out[bench] = rows
    return out


def format_seeds(rows_by: dict[str, list[SeedRow]]) -> str:
    """Markdown: one table per benchmark, AUC in % as mean ± std over the seeds."""
    header = ["Category", "Method", "seeds", "AUC@5", "AUC@10", "AUC@20", "failures",
              "ms/pair"]
    lines = ["# Results over seeds", "",
             "AUC in %, mean ± sample standard deviation over the training seeds.", ""]
    for bench, rows in rows_by.items():
        lines += markdown_block(bench, header, [(r.category, r.label, r.cells()) for r in rows],
                                text_columns=3)  # Category, Method, seeds
    return "\n".join(lines)
