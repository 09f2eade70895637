"""Relative-pose benchmark: run an estimator over a dataset, summarise, serialise, tabulate.

Protocol (LoFTR / SuperGlue): per pair err_R and err_t in degrees
(:func:`twoview.geometry.relative_pose_error` against ``T_0to1``), a failure counts as
``inf``; pose error = max(err_R, err_t); AUC at 5/10/20 degrees via
:func:`twoview.metrics.pose_auc`.

JSON schema of :meth:`BenchmarkResult.to_json_dict` (AUCs are fractions in [0, 1])::

    {"benchmark": str, "estimator": str, "settings": {str: value}, "n_pairs": int,
     "auc@5": float, "auc@10": float, "auc@20": float,
     "median_error": float | null, "failures": int,
     "per_pair": [{"id": str, "err_R": float | null, "err_t": float | null,
                   "time_s": float, "failure": str (only on a flagged failure)}, ...]}

Non-finite errors (failures; NaN is treated as a failure) are written as JSON ``null``,
so the file is strict JSON; :func:`load_results` reads ``null`` back as ``inf``.
``settings`` is what the estimator reports of itself (:meth:`Estimator.settings`: a classic
estimator's threshold, a learned one's test-time knobs); files without it read as ``{}``.

Example:
    >>> res = evaluate(build("magsac_px"), SyntheticTwoView("synthetic_easy"), max_pairs=100)
    >>> print(format_table([res]))
"""

from __future__ import annotations

import json
import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import torch
from tqdm.auto import tqdm

from twoview.data import collate_pairs
from twoview.errors import UsageError
from twoview.estimators.base import Estimator, EstimatorResult
from twoview.geometry import relative_pose_error
from twoview.metrics import pose_auc, pose_error

__all__ = ["THRESHOLDS", "BenchmarkResult", "evaluate", "format_settings", "format_table",
           "evaluate_interleaved", "load_results", "pair_errors"]

THRESHOLDS = (5, 10, 20)
"""AUC thresholds in degrees."""

SCHEMA_KEYS = ("benchmark", "estimator", "n_pairs", "auc@5", "auc@10", "auc@20",
               "median_error", "failures", "per_pair")
PAIR_KEYS = ("id", "err_R", "err_t", "time_s")


def _json_float(x: float) -> float | None:
    x = float(x)
    return x if math.isfinite(x) else None


def _from_json_float(x: float | None) -> float:
    return math.inf if x is None else float(x)


@dataclass
class BenchmarkResult:
    """Per-pair errors of one estimator on one benchmark, and their summary.

    Attributes:
        benchmark: benchmark (dataset split) name.
        estimator: estimator name.
        settings: the estimator's reported settings (``Estimator.settings()``), e.g.
            ``{"threshold_px": 2.0}``.
        per_pair: one ``{"id": str, "err_R": float, "err_t": float, "time_s": float}`` per
            pair, errors in degrees, ``inf`` for failures; a failure the estimator flagged
            also has ``"failure"``: its kind and reason, e.g. ``"cv2.error: ..."``.
    """

    benchmark: str
    estimator: str
    per_pair: list[dict[str, Any]] = field(default_factory=list)
    settings: dict[str, Any] = field(default_factory=dict)

    @property
    def n_pairs(self) -> int:
        """Number of evaluated pairs."""
        return len(self.per_pair)

    @property
    def errors(self) -> np.ndarray:
        """(n_pairs,) pose errors max(err_R, err_t) in degrees; NaN becomes inf."""
        err = pose_error([p["err_R"] for p in self.per_pair], [p["err_t"] for p in self.per_pair])
        return np.where(np.isnan(err), np.inf, err)

    @property
    def auc(self) -> dict[int, float]:
        """``{5: auc, 10: auc, 20: auc}`` as fractions.

        Raises:
            ValueError: when there are no pairs.
        """
        return pose_auc(self.errors, THRESHOLDS)

    @property
    def median_error(self) -> float:
        """Median pose error in degrees over all pairs (failures included as inf)."""
        return float(np.median(self.errors)) if self.n_pairs else math.nan

    @property
    def failures(self) -> int:
        """Number of pairs with a non-finite pose error."""
        return int(np.count_nonzero(~np.isfinite(self.errors)))

    def failure_kinds(self) -> dict[str, tuple[int, str]]:
        """Per failure kind (the ``failure`` text before its first ``": "``), how many
        flagged failures had it and the first one's full text."""
        kinds: dict[str, tuple[int, str]] = {}
        for p in self.per_pair:
            if p.get("failure"):
                kind = p["failure"].split(": ", 1)[0]
                count, example = kinds.get(kind, (0, p["failure"]))
                kinds[kind] = (count + 1, example)
        return kinds

    @property
    def ms_per_pair(self) -> float:
        """Mean estimator time per pair in milliseconds."""
        if not self.per_pair:
            return math.nan
        return 1000.0 * float(np.mean([p["time_s"] for p in self.per_pair]))

    def to_json_dict(self) -> dict[str, Any]:
        """The strict-JSON summary (schema in the module docstring)."""
        auc = self.auc
        return {
            "benchmark": self.benchmark,
            "estimator": self.estimator,
            "settings": dict(self.settings),
            "n_pairs": self.n_pairs,
            "auc@5": auc[5],
            "auc@10": auc[10],
            "auc@20": auc[20],
            "median_error": _json_float(self.median_error),
            "failures": self.failures,
            "per_pair": [
                {"id": str(p["id"]), "err_R": _json_float(p["err_R"]),
                 "err_t": _json_float(p["err_t"]), "time_s": float(p["time_s"]),
                 **({"failure": str(p["failure"])} if p.get("failure") else {})}
                for p in self.per_pair
            ],
        }

    @classmethod
    def from_json_dict(cls, data: dict[str, Any]) -> BenchmarkResult:
        """Inverse of :meth:`to_json_dict` (``null`` errors become ``inf``).

        Raises:
            ValueError: when keys of the schema are missing.
        """
        missing = [k for k in SCHEMA_KEYS if k not in data]
        if missing:
            raise UsageError(f"benchmark result JSON lacks keys {missing}")
        per_pair = [
            {"id": p["id"], "err_R": _from_json_float(p["err_R"]),
             "err_t": _from_json_float(p["err_t"]), "time_s": float(p["time_s"]),
             **({"failure": p["failure"]} if p.get("failure") else {})}
            for p in data["per_pair"]
        ]
        return cls(benchmark=data["benchmark"], estimator=data["estimator"], per_pair=per_pair,
                   settings=dict(data.get("settings") or {}))

    def write_json(self, path: str | Path) -> Path:
        """Write :meth:`to_json_dict` to ``path`` (parents created); returns the path."""
        path = Path(path)
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(json.dumps(self.to_json_dict(), indent=1, allow_nan=False) + "\n")
        return path


def load_results(path: str | Path) -> BenchmarkResult:
    """Read a file written by :meth:`BenchmarkResult.write_json`."""
    return BenchmarkResult.from_json_dict(json.loads(Path(path).read_text()))


def _benchmark_name(dataset: Any) -> str:
    for attr in ("benchmark", "split", "name"):
        value = getattr(dataset, attr, None)
        if isinstance(value, str):
            return value
    return type(dataset).__name__


def pair_errors(
    res: EstimatorResult, T_0to1: torch.Tensor
) -> tuple[float, float]:
    """(err_R, err_t) in degrees of one result against its (4, 4) ``T_0to1``; inf on failure."""
    if not res.success or res.R is None or res.t is None:
        return math.inf, math.inf
    T = torch.as_tensor(T_0to1, dtype=torch.float64)
    err_R, err_t = relative_pose_error(
        torch.as_tensor(res.R, dtype=torch.float64)[None],
        torch.as_tensor(res.t, dtype=torch.float64)[None], T[None, :3, :3], T[None, :3, 3],
    )
    return float(err_R[0]), float(err_t[0])


def evaluate(
    estimator: Estimator,
    dataset: Any,
    *,
    max_pairs: int | None = None,
    batch_size: int = 1,
    progress: bool = True,
    desc: str | None = None,
    benchmark: str | None = None,
) -> BenchmarkResult:
    """Run ``estimator`` on the first pairs of ``dataset`` and collect per-pair errors.

    Pairs are taken in index order, ``batch_size`` at a time, collated with
    :func:`twoview.data.collate_pairs` and passed to ``estimator.estimate_batch``.

    Args:
        estimator: any :class:`~twoview.estimators.Estimator`.
        dataset: indexable dataset whose items hold ``x0``, ``x1`` (M, 2), ``mask`` (M,),
            ``K0``, ``K1`` (3, 3), ``T_0to1`` (4, 4), optionally ``tau`` and ``pair_id``.
        max_pairs: evaluate only the first ``max_pairs`` pairs (None: all).
        batch_size: pairs per ``estimate_batch`` call (>= 1).
        progress: show a tqdm progress bar.
        desc: progress-bar label; defaults to "<estimator> on <benchmark>".
        benchmark: name stored in the result; defaults to the dataset's ``split``.

    Returns:
        BenchmarkResult with one entry per pair (failures have inf errors).

    Raises:
        ValueError: on ``batch_size < 1`` or when no pair would be evaluated.
    """
    if batch_size < 1:
        raise UsageError(f"batch_size must be >= 1, got {batch_size}")
    n = len(dataset) if max_pairs is None else min(int(max_pairs), len(dataset))
    if n <= 0:
        raise UsageError(f"evaluate: no pairs to evaluate (len={len(dataset)}, "
                         f"max_pairs={max_pairs})")
    bench = benchmark or _benchmark_name(dataset)
    name = getattr(estimator, "name", type(estimator).__name__)
    out = BenchmarkResult(benchmark=bench, estimator=name, settings=estimator.settings())
    with tqdm(total=n, desc=desc or f"{name} on {bench}", disable=not progress,
              unit="pair") as bar:
        for start in range(0, n, batch_size):
            idx = range(start, min(start + batch_size, n))
            batch = collate_pairs([dataset[i] for i in idx])
            results = estimator.estimate_batch(batch)
            if len(results) != len(idx):
                raise RuntimeError(f"{name}.estimate_batch returned {len(results)} results "
                                   f"for {len(idx)} pairs")
            ids = batch.get("pair_id", [str(i) for i in idx])
            for j, res in enumerate(results):
                err_R, err_t = pair_errors(res, batch["T_0to1"][j])
                out.per_pair.append({"id": str(ids[j]), "err_R": err_R, "err_t": err_t,
                                     "time_s": float(res.time_s), **_failure(res)})
            bar.update(len(idx))
    return out


def _failure(res: Any) -> dict[str, str]:
    """``{"failure": "<kind>: <reason>"}`` for a flagged failure, else ``{}``."""
    if res.success:
        return {}
    kind, reason = res.info.get("kind"), res.info.get("reason")
    return {"failure": ": ".join(str(x) for x in (kind, reason) if x) or "failure"}


def evaluate_interleaved(
    rows: Sequence[tuple[str, Estimator, int]], dataset: Any, *, chunk: int,
    max_pairs: int | None = None, progress: bool = True, benchmark: str | None = None,
) -> list[BenchmarkResult]:
    """Several estimators on the same pairs, chunk by chunk: every ``(label, estimator,
    batch_size)`` row runs on a chunk of ``chunk`` pairs (``batch_size`` pairs per
    ``estimate_batch`` call) before the next chunk, so a change of the machine's load hits
    every row alike and their ``ms/pair`` compare within the run.

    Returns:
        One :class:`BenchmarkResult` per row, in order, each named by its label (the same
        errors as :func:`evaluate` of that estimator alone).
    """
    n = len(dataset) if max_pairs is None else min(int(max_pairs), len(dataset))
    bench = benchmark or _benchmark_name(dataset)
    results = [BenchmarkResult(benchmark=bench, estimator=label, settings=est.settings())
               for label, est, _ in rows]
    with tqdm(total=n * len(rows), desc=f"{len(rows)} estimators on {bench}",
              disable=not progress, unit="pair") as bar:
        for start in range(0, n, chunk):
            part = [dataset[i] for i in range(start, min(start + chunk, n))]
            for (_label, est, batch_size), res in zip(rows, results, strict=True):
                out = evaluate(est, part, batch_size=batch_size, progress=False,
                               benchmark=bench)
                res.per_pair.extend(p if "pair_id" in item else {**p, "id": str(start + j)}
                                    for j, (p, item) in enumerate(zip(out.per_pair, part)))
                bar.update(len(part))
    return results


def _fmt(x: float, spec: str) -> str:
    return format(x, spec) if math.isfinite(x) else ("inf" if x > 0 else "nan")


def format_settings(settings: dict[str, Any]) -> str:
    """``threshold_px=2, sampler=prosac``: an estimator's settings as one table cell."""
    return ", ".join(f"{k}={format(v, 'g') if isinstance(v, float) else v}"
                     for k, v in settings.items())


def format_table(results: Sequence[BenchmarkResult], *, markdown: bool = False) -> str:
    """Summary table: benchmark, estimator, its settings (threshold, test-time knobs),
    AUC@5/10/20 (%), median error (deg), failures, ms/pair.

    Args:
        results: benchmark results, one row each, in the given order.
        markdown: a GitHub markdown table instead of aligned plain text.

    Returns:
        The table as a string (no trailing newline).
    """
    header = ["benchmark", "estimator", "settings", "AUC@5", "AUC@10", "AUC@20", "median (deg)",
              "failures", "ms/pair"]
    rows = []
    for r in results:
        auc = r.auc
        rows.append([r.benchmark, r.estimator, format_settings(r.settings),
                     *(f"{100 * auc[t]:.2f}" for t in THRESHOLDS),
                     _fmt(r.median_error, ".2f"), str(r.failures), _fmt(r.ms_per_pair, ".1f")])
    widths = [max(len(row[i]) for row in [header, *rows]) for i in range(len(header))]
    left = {0, 1, 2}

    def line(cells: list[str]) -> str:
        parts = [c.ljust(w) if i in left else c.rjust(w)
                 for i, (c, w) in enumerate(zip(cells, widths))]
        return ("| " + " | ".join(parts) + " |") if markdown else "  ".join(parts)

    lines = [line(header)]
    if markdown:
        lines.append("| " + " | ".join(
            "-" * w if i in left else "-" * (w - 1) + ":" for i, w in enumerate(widths)
        ) + " |")
    else:
        lines.append("  ".join("-" * w for w in widths))
    lines.extend(line(r) for r in rows)
    return "\n".join(lines)
