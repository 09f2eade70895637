"""Collect the results of runs and multiruns into paper-style tables and plots.

``python -m twoview.report <run or multirun dir> [--out DIR] [--bench FILE ...]`` finds
every results file under the directory (eval.py's ``results.json`` and train.py's
``final_eval/<benchmark>/<estimator>.json``, recognised by the
:mod:`twoview.evaluation` schema), labels each one with the ablation variables of its run
(read from ``config_resolved.yaml`` and ``.hydra/overrides.yaml``) and writes into ``--out``
(default ``<dir>/report``):

* ``results.md`` and ``results.tex``: one table per benchmark in the layout of the
  paper's Tables I/II (category, method, AUC@5/10/20 in %, plus pairs, failures, ms/pair);
* ``auc_curve.png``: recall vs pose-error threshold (0-30 deg), one subplot per benchmark;
* ``ablation_p.png``, ``ablation_eps.png``, ``ablation_iters.png``: AUC vs the variable,
  written only when the variable takes several values across runs (a grid such as
  ``hparams_search=ihls_ablation``);
* ``ablations.md`` and ``knob_<knob>.png`` instead, for the runs of the one-at-a-time
  ablation (``hparams_search=ihls_ablation_1d``, :mod:`~twoview.report.ablations`): one
  table and one plot per knob, AUC@5 against its value with the std over seeds, the default
  job on every line; ``grad_agreement.md`` from a ``benchmarks/grad_agreement.py`` JSON;
* ``implicit_vs_unrolled.png``: memory and time bars from the JSON of
  ``benchmarks/ihls.py`` / ``benchmarks/train_step.py`` found under the dir or passed with
  ``--bench``;
* ``seeds.md``: mean ± std over training seeds of the runs that differ only in ``seed``
  (``python train.py -m seed=0,1,2``), written when some row has several seeds;
* ``sweeps.md`` and ``threshold_sweeps.png``: AUC@5 against each classic estimator's
  threshold on the validation stream, from the ``scripts/sweep_threshold.py`` JSON in the
  dir itself or passed with ``--sweeps`` (files or directories, e.g. ``conf/protocol``).

The package: :mod:`~twoview.report.records` reads the files into rows,
:mod:`~twoview.report.tables` and :mod:`~twoview.report.plots` draw them,
:mod:`~twoview.report.seeds` aggregates seeds, :mod:`~twoview.report.sweeps` reads and draws
the validation sweeps, :mod:`~twoview.report.ablations` reads the one-at-a-time ablation;
this module writes them all.

Example:
    >>> paths = write_report("multirun/train/2025-01-01_00-00-00_000000")
    >>> print(paths["results.md"].read_text())
"""

from __future__ import annotations

import argparse
import json
import sys
from collections.abc import Sequence
from pathlib import Path

import yaml

from twoview.report.ablations import (
    collect_points,
    format_ablations,
    format_grad_agreement,
    knob_lines,
    load_grad_agreement,
)
from twoview.report.plots import plot_all
from twoview.report.records import (
    ABLATION_VARS,
    CATEGORIES,
    Record,
    collect,
    is_bench_json,
    load_record,
    rows_by_benchmark,
)
from twoview.report.seeds import aggregate_seeds, format_seeds
from twoview.report.sweeps import format_sweeps, load_sweeps, plot_sweeps
from twoview.report.tables import format_latex, format_markdown

__all__ = ["ABLATION_VARS", "CATEGORIES", "Record", "aggregate_seeds", "collect",
           "collect_points", "format_ablations", "format_latex", "format_markdown",
           "format_seeds", "format_sweeps", "knob_lines", "load_record", "load_sweeps", "main",
           "plot_sweeps", "rows_by_benchmark", "write_report"]


def write_report(root: str | Path, out: str | Path | None = None,
                 bench: Sequence[str | Path] = (),
                 sweeps: Sequence[str | Path] = ()) -> dict[str, Path]:
    """Collect the results under ``root`` and write the tables and plots.

    Args:
        root: a run or multirun directory (or a directory of sweep JSON only).
        out: output directory (default ``<root>/report``).
        bench: extra ``benchmarks/ihls.py`` / ``train_step.py`` JSON files.
        sweeps: ``scripts/sweep_threshold.py`` JSON files or directories of them (those
            directly in ``root`` are always read).

    Returns:
        ``{file name: path}`` of every file written.

    Raises:
        FileNotFoundError: when ``root`` or a ``bench`` file does not exist.
        ValueError: when neither a results file nor a sweep is found, a results file
            lacks a field, or a ``bench`` or ``sweeps`` file is not of its kind.
    """
    root = Path(root)
    out_dir = Path(out) if out is not None else root / "report"
    records, bench_data = collect(root, exclude=out_dir.resolve())
    for path in map(Path, bench):
        data = json.loads(path.read_text())
        if not is_bench_json(data):
            raise ValueError(f"{path}: not a benchmarks/ihls.py or train_step.py JSON "
                             "(no 'backward' or 'rows' list)")
        bench_data.append((path, data))
    sweep_data = load_sweeps([root, *sweeps])
    if not records and not sweep_data:
        raise ValueError(f"{root}: no results files (results.json or final_eval/*/*.json) "
                         "and no sweep JSON")
    out_dir.mkdir(parents=True, exist_ok=True)
    written: dict[str, Path] = {}
    lines = knob_lines(collect_points(root, records, exclude=out_dir.resolve()))
    if lines:
        written["ablations.md"] = out_dir / "ablations.md"
        written["ablations.md"].write_text(format_ablations(lines))
    agreement = load_grad_agreement(root, exclude=out_dir.resolve())
    if agreement:
        written["grad_agreement.md"] = out_dir / "grad_agreement.md"
        written["grad_agreement.md"].write_text(format_grad_agreement(agreement))
    if records:
        seeds_by = aggregate_seeds(records)
        rows_by = rows_by_benchmark(records)
        written["results.md"] = out_dir / "results.md"
        written["results.tex"] = out_dir / "results.tex"
        written["results.md"].write_text(format_markdown(rows_by))
        written["results.tex"].write_text(format_latex(rows_by))
        written.update(plot_all(rows_by, bench_data, out_dir, lines))
        if any(len(row.seeds) > 1 for rows in seeds_by.values() for row in rows):
            written["seeds.md"] = out_dir / "seeds.md"
            written["seeds.md"].write_text(format_seeds(seeds_by))
    if sweep_data:
        written["sweeps.md"] = out_dir / "sweeps.md"
        written["sweeps.md"].write_text(format_sweeps(sweep_data))
        written["threshold_sweeps.png"] = plot_sweeps(sweep_data,
                                                      out_dir / "threshold_sweeps.png")
    return written


def main(argv: Sequence[str] | None = None) -> int:
    """CLI entry point; returns the exit status (errors are printed as one line)."""
    parser = argparse.ArgumentParser(prog="python -m twoview.report",
                                     description=__doc__.splitlines()[0])
    parser.add_argument("dir", type=Path, help="a run or multirun directory")
    parser.add_argument("--out", type=Path, default=None, help="default: <dir>/report")
    parser.add_argument("--bench", type=Path, action="append", default=[],
                        help="a benchmarks/ihls.py or train_step.py JSON (repeatable)")
    parser.add_argument("--sweeps", type=Path, action="append", default=[],
                        help="a scripts/sweep_threshold.py JSON or a directory of them, "
                             "e.g. conf/protocol (repeatable)")
    args = parser.parse_args(argv)
    try:
        written = write_report(args.dir, args.out, args.bench, args.sweeps)
    except (ValueError, FileNotFoundError, json.JSONDecodeError, yaml.YAMLError) as err:
        print(f"error: {err}", file=sys.stderr)
        return 1
    if "seeds.md" in written:
        print(written["seeds.md"].read_text())
    for path in written.values():
        print(f"wrote {path}")
    return 0
