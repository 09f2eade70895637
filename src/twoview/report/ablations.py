"""The one-at-a-time ablation in the report: one line per knob through the default job.

A run of the study (``python train.py -m hparams_search=ihls_ablation_1d``, conf/ablation)
names its point in its resolved config, ``ablation: {knob, key, value}`` (``knob:
default`` for the default job), and leaves three kinds of files in its run directory:

* ``final_eval/<benchmark>/learned.json`` and ``learned@paper.json``: the test AUCs of the
  deployed estimator and of the paper's pipeline (:mod:`twoview.report.records` reads them);
* ``run_summary.json`` (:class:`twoview.lit.ablation.RunSummary`): the validation AUCs of
  the kept epoch under both pipelines, the step time, peak memory and IHLS iterations.

:func:`collect_points` reads them, :func:`knob_lines` puts the default job's runs on every
knob's line (at the value the default job has for that knob's key) and groups the runs of a
value over their seeds, :func:`format_ablations` writes one Markdown table per knob (mean
± sample std over seeds, and the seed count); :func:`twoview.report.plots.plot_knob` draws
each line. A ``benchmarks/grad_agreement.py`` JSON under the directory adds its table.
"""

from __future__ import annotations

import json
import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import yaml

from twoview.report.records import ABLATION_VARS, Record, config_lookup, format_value
from twoview.report.seeds import mean_std, run_seed
from twoview.report.tables import markdown_block

__all__ = ["GRAD_AGREEMENT_KIND", "PIPELINES", "KnobLine", "Point", "PointRun", "collect_points",
           "format_ablations", "format_grad_agreement", "knob_lines", "load_grad_agreement"]

PIPELINES: dict[str, tuple[str, str]] = {
    "deployed": ("learned", "val/auc@{t}"),
    "paper": ("learned@paper", "val/head_auc@{t}"),
}
"""Pipeline -> (its test row in final_eval, its validation metric in run_summary.json)."""

GRAD_AGREEMENT_KIND = "twoview.grad_agreement"
"""The ``kind`` of a ``benchmarks/grad_agreement.py`` JSON."""

THRESHOLDS = (5, 10, 20)


@dataclass
class PointRun:
    """One run of the study.

    Attributes:
        run_dir: its directory.
        knob: the knob of its point (``default`` for the default job).
        key: the config key the knob sets (None for the default job).
        value: the knob's value (None for the default job).
        seed: the run's seed.
        config: its resolved config.
        summary: its ``run_summary.json`` (empty when missing).
        test: ``{(benchmark, estimator): record}`` of its final evaluation.
    """

    run_dir: Path
    knob: str
    key: str | None
    value: Any
    seed: int | None
    config: dict[str, Any]
    summary: dict[str, Any] = field(default_factory=dict)
    test: dict[tuple[str, str], Record] = field(default_factory=dict)

    def test_auc(self, benchmark: str, pipeline: str, t: int) -> float | None:
        """Test AUC@t (%) of a pipeline on a benchmark (None: not evaluated)."""
        rec = self.test.get((benchmark, PIPELINES[pipeline][0]))
        return None if rec is None else rec.auc[t]

    def val_auc(self, pipeline: str, t: int) -> float | None:
        """Validation AUC@t (%) of a pipeline at the kept epoch (None: not recorded)."""
        value = (self.summary.get("val") or {}).get(PIPELINES[pipeline][1].format(t=t))
        return None if value is None else 100.0 * float(value)

    def cost(self, key: str) -> float | None:
        """A ``cost`` entry of the summary (``step_ms``, ``peak_mib``, ...), None if absent."""
        value = (self.summary.get("cost") or {}).get(key)
        return None if value is None else float(value)


@dataclass
class Point:
    """One value on a knob's line, over its seeds.

    Attributes:
        value: the knob's value.
        is_default: the default job's value.
        runs: one run per seed, in increasing seed order.
    """

    value: Any
    is_default: bool
    runs: list[PointRun]

    @property
    def seeds(self) -> list[int | None]:
        return [r.seed for r in self.runs]

    def values(self, get: Callable[[PointRun], float | None]) -> list[float]:
        """``get`` of every run that has it."""
        return [v for v in (get(r) for r in self.runs) if v is not None and math.isfinite(v)]

    def mean_std(self, get: Callable[[PointRun], float | None]) -> tuple[float, float]:
        """Mean and sample std (ddof 1; 0 with one seed, nan with none) of ``get``."""
        vals = self.values(get)
        if not vals:
            return math.nan, math.nan
        return float(np.mean(vals)), float(np.std(vals, ddof=1)) if len(vals) > 1 else 0.0


@dataclass
class KnobLine:
    """The points of one knob, the default job's among them, in plotting order.

    Attributes:
        knob: its name (``p``, ``eps``, ``M``, ...).
        key: the config key it sets.
        points: one per value.
    """

    knob: str
    key: str
    points: list[Point]

    @property
    def numeric(self) -> bool:
        """Every value is a number (not a bool): a numeric x axis."""
        return all(isinstance(p.value, int | float) and not isinstance(p.value, bool)
                   for p in self.points)

    @property
    def benchmarks(self) -> list[str]:
        """The test benchmarks of its runs, in order of first appearance."""
        found = [b for p in self.points for r in p.runs for b, _ in r.test]
        return list(dict.fromkeys(found))


def _number(value: Any) -> Any:
    """YAML reads 1e-6 (no dot) as a string: a number when it reads as one."""
    if isinstance(value, str):
        try:
            return float(value)
        except ValueError:
            return value
    return value


def collect_points(root: str | Path, records: Sequence[Record] = (), *,
                   exclude: Path | None = None) -> list[PointRun]:
    """Every run of the study under ``root``: its point, seed, summary and test records.

    Args:
        root: the multirun directory (or a directory of several).
        records: the results of :func:`twoview.report.records.collect`, matched to their
            runs by ``run_dir``.
        exclude: a directory to skip (the report's own output).

    Returns:
        The runs whose ``config_resolved.yaml`` names an ``ablation.knob``, by directory.
    """
    root = Path(root)
    by_dir: dict[Path, list[Record]] = {}
    for rec in records:
        if rec.run_dir is not None:
            by_dir.setdefault(rec.run_dir.resolve(), []).append(rec)
    out = []
    for cfg_path in sorted(root.rglob("config_resolved.yaml")):
        run_dir = cfg_path.parent
        if exclude is not None and exclude in run_dir.resolve().parents:
            continue
        cfg = yaml.safe_load(cfg_path.read_text()) or {}
        point = cfg.get("ablation")
        if not isinstance(point, dict) or not point.get("knob"):
            continue
        summary_path = run_dir / "run_summary.json"
        summary = json.loads(summary_path.read_text()) if summary_path.exists() else {}
        test = {(r.benchmark, r.estimator): r for r in by_dir.get(run_dir.resolve(), [])}
        out.append(PointRun(run_dir, str(point["knob"]), point.get("key"),
                            _number(point.get("value")), run_seed(run_dir), cfg, summary, test))
    return out


def _sort_key(value: Any) -> tuple:
    if isinstance(value, bool):
        return (0, -int(value), "")  # True (on) first
    if isinstance(value, int | float):
        return (1, float(value), "")
    return (2, 0.0, str(value))


def knob_lines(runs: Sequence[PointRun]) -> list[KnobLine]:
    """One line per knob (in the order of :data:`~twoview.report.records.ABLATION_VARS`,
    then by name), the default job's runs on each.

    A value's runs are grouped over seeds (a second run with a seed already there, a rerun,
    is dropped). The default runs sit at the default job's value of the knob's key;
    numeric values are sorted, other values follow the default in name order.
    """
    defaults = [r for r in runs if r.knob == "default"]
    keys: dict[str, str] = {}
    for r in runs:
        if r.knob != "default" and r.key:
            keys.setdefault(r.knob, str(r.key))
    lines = []
    for knob, key in keys.items():
        groups: dict[str, tuple[Any, bool, dict[Any, PointRun]]] = {}
        members = [(r, r.value, False) for r in runs if r.knob == knob]
        members += [(r, _number(config_lookup(r.config, key)), True) for r in defaults]
        for run, value, is_default in members:
            label = format_value(key, value)
            _, was_default, by_seed = groups.setdefault(label, (value, is_default, {}))
            by_seed.setdefault(run.seed, run)
            groups[label] = (value, was_default or is_default, by_seed)
        points = [Point(value, is_default,
                        [by_seed[s] for s in sorted(by_seed, key=lambda s: (s is None, s or 0))])
                  for value, is_default, by_seed in groups.values()]
        if all(isinstance(p.value, int | float) and not isinstance(p.value, bool)
               for p in points):
            points.sort(key=lambda p: float(p.value))
        else:
            points.sort(key=lambda p: (not p.is_default, _sort_key(p.value)))
        lines.append(KnobLine(knob, key, points))
    order = list(ABLATION_VARS)
    lines.sort(key=lambda ln: (order.index(ln.key) if ln.key in order else len(order), ln.knob))
    return lines


def _cell(point: Point, get: Callable[[PointRun], float | None], spec: str = ".1f") -> str:
    vals = point.values(get)
    return mean_std(vals, spec) if vals else "n/a"


def _aucs(point: Point, get: Callable[[PointRun, int], float | None]) -> str:
    return " / ".join(_cell(point, lambda r, t=t: get(r, t)) for t in THRESHOLDS)


def _columns(line: KnobLine) -> list[tuple[str, Callable[[Point], str]]]:
    cols: list[tuple[str, Callable[[Point], str]]] = []
    for bench in line.benchmarks:
        for pipe in PIPELINES:
            cols.append((f"test {bench}, {pipe}",
                         lambda p, b=bench, q=pipe: _aucs(p, lambda r, t: r.test_auc(b, q, t))))
    for pipe in PIPELINES:
        cols.append((f"val, {pipe}", lambda p, q=pipe: _aucs(p, lambda r, t: r.val_auc(q, t))))
    cols += [("step (ms)", lambda p: _cell(p, lambda r: r.cost("step_ms"), ".0f")),
             ("peak (MiB)", lambda p: _cell(p, lambda r: r.cost("peak_mib"), ".1f")),
             ("IHLS iters", lambda p: _cell(p, lambda r: r.cost("train_solver_iters"), ".1f"))]
    return cols


def format_ablations(lines: Sequence[KnobLine]) -> str:
    """Markdown: one table per knob, one row per value (the default's in bold)."""
    out = ["# One-at-a-time ablation", "",
           "AUC in % as AUC@5 / AUC@10 / AUC@20, each the mean ± sample std (ddof 1) over the "
           "seeds listed (the bare value for one seed). deployed: `estimator=learned`; paper: "
           "the head's own start and M IHLS steps, no pose step (`learned@paper` on test, "
           "`val/head_auc` in validation). val: the epoch whose checkpoint is kept. step: "
           "median training-step time; peak: peak memory of the tensors of a training step; "
           "IHLS iters: mean IHLS steps per solve in training.", ""]
    for line in lines:
        cols = _columns(line)
        header = ["value", "seeds", *(name for name, _ in cols)]
        rows = []
        for p in line.points:
            value = format_value(line.key, p.value)
            label = f"**{value}** (default)" if p.is_default else value
            seeds = ",".join("-" if s is None else str(s) for s in p.seeds)
            rows.append((label, seeds, [fn(p) for _, fn in cols]))
        out += markdown_block(f"{line.knob} (`{line.key}`)", header, rows)
    return "\n".join(out)


def load_grad_agreement(root: str | Path, *, exclude: Path | None = None
                        ) -> list[tuple[Path, dict[str, Any]]]:
    """``(path, data)`` of every ``benchmarks/grad_agreement.py`` JSON under ``root``."""
    found = []
    for path in sorted(Path(root).rglob("*.json")):
        if exclude is not None and exclude in path.resolve().parents:
            continue
        try:
            data = json.loads(path.read_text())
        except (json.JSONDecodeError, UnicodeDecodeError):
            continue
        if isinstance(data, dict) and data.get("kind") == GRAD_AGREEMENT_KIND:
            found.append((path, data))
    return found


def format_grad_agreement(found: Sequence[tuple[Path, dict[str, Any]]]) -> str:
    """Markdown: one table per gradient-agreement JSON, one row per backward variant."""
    out = ["# Gradient agreement", ""]
    for path, data in found:
        out += [f"`{data.get('command', path.name)}`", "",
                f"Reference: `{data.get('reference')}`; {data.get('note', '')}", "",
                "| variant | cosine | rel. error | norm ratio | cosine g_init | cosine g_ref "
                "| loss | IHLS iters | converged |",
                "| --- | ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: |"]
        for row in data.get("variants", []):
            cells = [f"{float(row.get(k, math.nan)):.6f}" for k in
                     ("cosine", "rel_error", "norm_ratio", "cosine/head.g_init",
                      "cosine/head.g_ref")]
            cells += [f"{float(row.get('loss', math.nan)):.4f}",
                      f"{float(row.get('solver_iters', math.nan)):.1f}",
                      f"{100 * float(row.get('frac_converged', math.nan)):.0f}%"]
            label = row.get("variant")
            if row.get("settings"):
                label = f"{label} ({row['settings']})"
            out.append(f"| {label} | " + " | ".join(cells) + " |")
        out.append("")
    return "\n".join(out)
