"""Results files of runs and multiruns, read into :class:`Record` rows of the report.

A results file is eval.py's ``results.json`` or train.py's
``final_eval/<benchmark>/<estimator>.json`` (the :mod:`twoview.evaluation` schema). Each
record carries the ablation variables of its run, read from ``config_resolved.yaml`` and
``.hydra/overrides.yaml``; :func:`rows_by_benchmark` de-duplicates and labels them.
"""

from __future__ import annotations

import json
import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import yaml

from twoview.estimators import available_estimators, requires_checkpoint
from twoview.evaluation import PAIR_KEYS, SCHEMA_KEYS

__all__ = ["ABLATION_VARS", "CATEGORIES", "Record", "collect", "format_value", "is_bench_json",
           "load_record", "rows_by_benchmark", "run_variables"]

ABLATION_VARS: dict[str, str] = {
    "solver.p": "p", "solver.eps": "eps", "solver.max_iters": "K",
    "model.iterations": "M", "solver.backward": "backward", "solver.unroll_depth": "depth",
    "model.use_tau": "tau",
}
"""Config keys labelled in the tables, and their short names."""

CATEGORIES: dict[str, tuple[str, ...]] = {
    "classic": ("ransac", "magsac", "magsac_px", "poselib", "lsq", "ihls"),
    "learned": tuple(sorted((n for n in available_estimators() if requires_checkpoint(n)),
                            key=lambda n: (n != "learned", n))),
}
"""Estimator names of each table category, in table order; others go under "other". The
learned ones are the registered estimators built from a checkpoint."""

_ORDER = [name for names in CATEGORIES.values() for name in names]


@dataclass
class Record:
    """One results file: its summary, per-pair errors and the run's ablation variables.

    Attributes:
        path: the results JSON.
        benchmark: benchmark name.
        estimator: estimator name.
        n_pairs: number of evaluated pairs.
        auc: ``{5: %, 10: %, 20: %}`` AUC in percent.
        failures: number of failed pairs.
        errors: (n_pairs,) pose errors max(err_R, err_t) in degrees, inf for failures.
        ms_per_pair: mean estimator time per pair in milliseconds (nan when no pairs).
        run_dir: the run directory the file belongs to (None when none was found).
        variables: ablation variable values of the run, keyed by config key.
        label: method label of the table row (set by :func:`rows_by_benchmark`).
    """

    path: Path
    benchmark: str
    estimator: str
    n_pairs: int
    auc: dict[int, float]
    failures: int
    errors: np.ndarray
    ms_per_pair: float
    run_dir: Path | None = None
    variables: dict[str, Any] = field(default_factory=dict)
    label: str = ""

    @property
    def category(self) -> str:
        """Table category of the estimator (classic, learned or other)."""
        for cat, names in CATEGORIES.items():
            if self.estimator in names:
                return cat
        return "other"

    def fingerprint(self) -> tuple:
        """What identifies identical results (timings aside), for de-duplication."""
        return (self.n_pairs, tuple(round(self.auc[t], 9) for t in (5, 10, 20)),
                tuple(np.round(self.errors, 9).tolist()))


def _is_results_candidate(path: Path, data: Any) -> bool:
    if not isinstance(data, dict):
        return False
    if path.name == "results.json" or path.parent.parent.name == "final_eval":
        return True
    return "benchmark" in data and "estimator" in data


def is_bench_json(data: Any) -> bool:
    """Whether parsed JSON is a ``benchmarks/ihls.py`` / ``train_step.py`` result."""
    if not isinstance(data, dict):
        return False
    rows = data.get("backward")
    if isinstance(rows, list) and rows and isinstance(rows[0], dict) and "mode" in rows[0]:
        return True
    rows = data.get("rows")
    return isinstance(rows, list) and bool(rows) and isinstance(rows[0], dict) \
        and "backward" in rows[0]


def _float(x: Any) -> float:
    return math.inf if x is None else float(x)


def load_record(path: str | Path, data: dict[str, Any] | None = None) -> Record:
    """Read and validate one results JSON.

    Args:
        path: the file.
        data: its parsed content, when already read.

    Returns:
        The record, without run variables.

    Raises:
        ValueError: naming the file and the field, when a field of the schema is missing.
    """
    path = Path(path)
    if data is None:
        data = json.loads(path.read_text())
    if not isinstance(data, dict):
        raise ValueError(f"{path}: not a results file (expected a JSON object)")
    for key in SCHEMA_KEYS:
        if key not in data:
            raise ValueError(f"{path}: results file lacks field '{key}'")
    per_pair = data["per_pair"]
    if not isinstance(per_pair, list):
        raise ValueError(f"{path}: field 'per_pair' must be a list")
    for i, pair in enumerate(per_pair):
        for key in PAIR_KEYS:
            if not isinstance(pair, dict) or key not in pair:
                raise ValueError(f"{path}: per_pair[{i}] lacks field '{key}'")
    err = np.array([max(_float(p["err_R"]), _float(p["err_t"])) for p in per_pair], float)
    err = np.where(np.isnan(err), np.inf, err)
    times = [float(p["time_s"]) for p in per_pair]
    return Record(
        path=path, benchmark=str(data["benchmark"]), estimator=str(data["estimator"]),
        n_pairs=int(data["n_pairs"]), auc={t: 100.0 * float(data[f"auc@{t}"]) for t in (5, 10, 20)},
        failures=int(data["failures"]), errors=err,
        ms_per_pair=1000.0 * float(np.mean(times)) if times else math.nan,
    )


def _run_dir(path: Path, root: Path) -> Path | None:
    """The nearest ancestor of ``path`` (up to ``root``) that holds a run's config."""
    for parent in path.parents:
        if (parent / "config_resolved.yaml").exists() or (parent / ".hydra").is_dir():
            return parent
        if parent == root:
            break
    return None


def config_lookup(cfg: Any, key: str | None) -> Any:
    """``cfg["a"]["b"]`` for key ``"a.b"``; None where a part is missing or key is None."""
    if key is None:
        return None
    for part in key.split("."):
        if not isinstance(cfg, dict) or part not in cfg:
            return None
        cfg = cfg[part]
    return cfg


def _parse_value(text: str) -> Any:
    try:
        return yaml.safe_load(text)
    except yaml.YAMLError:
        return text


def run_variables(run_dir: Path | None) -> dict[str, Any]:
    """Ablation variables of a run: ``config_resolved.yaml``, then ``.hydra/overrides.yaml``.

    Args:
        run_dir: the run directory (None: no variables).

    Returns:
        ``{config key: value}`` for the keys of :data:`ABLATION_VARS` that the run sets.
    """
    out: dict[str, Any] = {}
    if run_dir is None:
        return out
    for cfg_path in (run_dir / "config_resolved.yaml", run_dir / ".hydra" / "config.yaml"):
        if cfg_path.exists():
            cfg = yaml.safe_load(cfg_path.read_text()) or {}
            for key in ABLATION_VARS:
                value = config_lookup(cfg, key)
                if value is not None and not isinstance(value, (dict, list)):
                    out[key] = value
            break
    overrides = run_dir / ".hydra" / "overrides.yaml"
    if overrides.exists():
        for item in yaml.safe_load(overrides.read_text()) or []:
            key, sep, value = str(item).lstrip("+~").partition("=")
            if sep and key in ABLATION_VARS:
                out[key] = _parse_value(value)
    for key, value in out.items():  # YAML reads 1e-6 (no dot) as a string
        if isinstance(value, str):
            try:
                out[key] = float(value) if key != "solver.backward" else value
            except ValueError:
                pass
    return out


def collect(root: str | Path, *, exclude: Path | None = None
            ) -> tuple[list[Record], list[tuple[Path, dict]]]:
    """Every results file and benchmark JSON under ``root``.

    Args:
        root: a run or multirun directory.
        exclude: a directory to skip (the report's own output).

    Returns:
        ``(records, bench)``: the results, labelled with their run variables, and
        ``(path, data)`` of each ``benchmarks/ihls.py`` / ``train_step.py`` JSON.

    Raises:
        FileNotFoundError: when ``root`` is not a directory.
        ValueError: when a results file lacks a field of the schema.
    """
    root = Path(root)
    if not root.is_dir():
        raise FileNotFoundError(f"not a directory: {root}")
    records, bench = [], []
    for path in sorted(root.rglob("*.json")):
        if exclude is not None and exclude in path.resolve().parents:
            continue
        try:
            data = json.loads(path.read_text())
        except (json.JSONDecodeError, UnicodeDecodeError):
            continue
        if is_bench_json(data):
            bench.append((path, data))
        elif _is_results_candidate(path, data):
            record = load_record(path, data)
            record.run_dir = _run_dir(path, root)
            record.variables = run_variables(record.run_dir)
            records.append(record)
    return records, bench


def format_value(key: str, value: Any) -> str:
    """Short text of an ablation value (``1e-06``, ``0.25``, ``implicit``, ``True``)."""
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        return str(value)
    return f"{value:g}"


def _sort_key(value: Any) -> tuple:
    return (0, float(value), "") if isinstance(value, (int, float)) else (1, 0.0, str(value))


def rows_by_benchmark(records: Sequence[Record]) -> dict[str, list[Record]]:
    """Table rows per benchmark: de-duplicated, labelled and in category order.

    Runs of a multirun evaluate the classic estimators again with identical results; those
    collapse into one row (learned estimators never collapse: with M = 0, say, runs that
    differ only in solver.p give equal results but are distinct grid points). When several
    rows keep one estimator name, each label lists the ablation values that differ among
    them, e.g. ``learned (p=0.25, M=2)``.

    Args:
        records: as returned by :func:`collect`.

    Returns:
        ``{benchmark: rows}`` in order of first appearance of the benchmark.
    """
    groups: dict[str, dict[str, list[Record]]] = {}
    for rec in records:
        group = groups.setdefault(rec.benchmark, {}).setdefault(rec.estimator, [])
        if rec.category == "learned" or all(
                rec.fingerprint() != other.fingerprint() for other in group):
            group.append(rec)
    out: dict[str, list[Record]] = {}
    for bench, by_est in groups.items():
        rows: list[Record] = []
        names = sorted(by_est, key=lambda n: (_ORDER.index(n) if n in _ORDER else len(_ORDER), n))
        for name in names:
            group = by_est[name]
            keys = [k for k in ABLATION_VARS
                    if len({format_value(k, r.variables.get(k)) for r in group}) > 1]
            group.sort(key=lambda r: [_sort_key(r.variables.get(k)) for k in keys])
            for rec in group:
                parts = [f"{ABLATION_VARS[k]}={format_value(k, rec.variables.get(k))}"
                         for k in keys]
                rec.label = f"{name} ({', '.join(parts)})" if parts else name
            labels = [r.label for r in group]
            for rec in group:
                if labels.count(rec.label) > 1:
                    run = rec.run_dir.name if rec.run_dir is not None else rec.path.parent.name
                    rec.label = f"{rec.label} [run {run}]"
            rows.extend(group)
        rows.sort(key=lambda r: list(CATEGORIES).index(r.category)
                  if r.category in CATEGORIES else len(CATEGORIES))
        out[bench] = rows
    return out
