"""The pictures of the report (matplotlib, Agg backend).

Every plot is one PNG with one subplot per benchmark (``auc_curve.png``, ``ablation_*.png``)
or per benchmark JSON (``implicit_vs_unrolled.png``); a one-at-a-time ablation
(:mod:`twoview.report.ablations`) gets one ``knob_<knob>.png`` per knob instead of the
grid's ``ablation_*.png``.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import Any

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
from matplotlib.ticker import MaxNLocator  # noqa: E402

from twoview.report.ablations import PIPELINES, KnobLine  # noqa: E402
from twoview.report.records import Record, format_value  # noqa: E402

__all__ = ["ABLATION_PLOTS", "plot_ablation", "plot_all", "plot_auc_curve",
           "plot_implicit_vs_unrolled", "plot_knob", "recall_curve"]

ABLATION_PLOTS: dict[str, tuple[str, ...]] = {
    "ablation_p.png": ("solver.p",),
    "ablation_eps.png": ("solver.eps",),
    "ablation_iters.png": ("solver.max_iters", "model.iterations"),
}
"""Ablation plot file -> the config keys it shows (one subplot column each)."""

_XLABEL = {"solver.p": "p (solver.p)", "solver.eps": "eps (solver.eps)",
           "solver.max_iters": "K = IHLS iterations cap (solver.max_iters)",
           "model.iterations": "M = refinement steps (model.iterations)",
           "solver.backward": "backward (solver.backward, @depth: solver.unroll_depth)",
           "model.use_tau": "side features tau (model.use_tau)"}
_THRESHOLDS = (5, 10, 20)


def recall_curve(errors: np.ndarray, thresholds: np.ndarray) -> np.ndarray:
    """Fraction of pairs whose pose error is at most each threshold.

    Args:
        errors: (N,) pose errors in degrees (inf for failures).
        thresholds: (T,) thresholds in degrees.

    Returns:
        (T,) recall in [0, 1] (zeros when N = 0).
    """
    errors = np.asarray(errors, float)
    if errors.size == 0:
        return np.zeros(len(thresholds))
    return (errors[None, :] <= np.asarray(thresholds, float)[:, None]).mean(axis=1)


def _grid(n: int, ncols: int = 1, width: float = 5.0, height: float = 3.8):
    fig, axes = plt.subplots(n, ncols, figsize=(width * ncols, height * n), squeeze=False)
    return fig, axes


def _save(fig: Any, path: Path) -> Path:
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def plot_auc_curve(rows_by: dict[str, list[Record]], path: Path,
                   max_deg: float = 30.0) -> Path:
    """Recall vs pose-error threshold (0 to ``max_deg``), one line per method, one subplot
    per benchmark (side by side)."""
    thr = np.linspace(0.0, max_deg, 301)
    fig, axes = plt.subplots(1, len(rows_by), figsize=(5.5 * len(rows_by), 4.2), squeeze=False)
    for ax, (bench, rows) in zip(axes[0], rows_by.items()):
        for rec in rows:
            style = "-" if rec.category == "learned" else "--"
            ax.plot(thr, 100.0 * recall_curve(rec.errors, thr), style, label=rec.label)
        ax.set(title=bench, xlabel="pose error threshold (deg)", ylabel="recall (%)",
               xlim=(0, max_deg), ylim=(0, 100))
        ax.grid(alpha=0.3)
        ax.legend(fontsize=7, loc="lower right")
    return _save(fig, path)


def _varying(rows: Sequence[Record], key: str) -> bool:
    values = {rec.variables.get(key) for rec in rows if rec.variables.get(key) is not None}
    return len(values) > 1


def ablation_keys(rows_by: dict[str, list[Record]]) -> dict[str, list[str]]:
    """The ablation plots to draw: file name -> the keys of it that vary in some benchmark."""
    out: dict[str, list[str]] = {}
    for name, keys in ABLATION_PLOTS.items():
        varying = [k for k in keys if any(_varying(rows, k) for rows in rows_by.values())]
        if varying:
            out[name] = varying
    return out


def _ablation_axis(ax: Any, rows: Sequence[Record], key: str, bench: str) -> None:
    by_est: dict[str, list[Record]] = {}
    for rec in rows:
        if rec.variables.get(key) is not None:
            by_est.setdefault(rec.estimator, []).append(rec)
    styles = ["-o", "--s", ":^", "-.d"]
    colors = {5: "tab:blue", 10: "tab:orange", 20: "tab:green"}
    for j, (est, recs) in enumerate(sorted(by_est.items())):
        if not _varying(recs, key):
            continue
        xs = sorted({float(r.variables[key]) for r in recs})
        for t in _THRESHOLDS:
            pts = [(float(r.variables[key]), r.auc[t]) for r in recs]
            means = [np.mean([a for x, a in pts if x == v]) for v in xs]
            ax.plot(xs, means, styles[j % len(styles)], color=colors[t],
                    label=f"{est} AUC@{t}")
            if len(pts) > len(xs):  # other variables vary too: show every run faintly
                ax.scatter(*zip(*pts), s=10, color=colors[t], alpha=0.3)
    if key == "solver.eps":
        ax.set_xscale("log")
    elif key == "solver.max_iters":
        ax.set_xscale("log")
    else:
        ax.xaxis.set_major_locator(MaxNLocator(integer=key == "model.iterations"))
    ax.set(title=bench, xlabel=_XLABEL.get(key, key), ylabel="AUC (%)")
    ax.grid(alpha=0.3)
    if ax.get_legend_handles_labels()[0]:
        ax.legend(fontsize=7)
    else:
        ax.text(0.5, 0.5, f"{key} not varied here", ha="center", va="center",
                transform=ax.transAxes, color="gray")


def plot_ablation(rows_by: dict[str, list[Record]], keys: Sequence[str], path: Path) -> Path:
    """AUC@5/10/20 vs each of ``keys``: one row of subplots per benchmark, one column per
    key. Lines are means over the runs sharing the value (each run a faint dot when other
    variables vary as well)."""
    fig, axes = _grid(len(rows_by), len(keys))
    for i, (bench, rows) in enumerate(rows_by.items()):
        for j, key in enumerate(keys):
            _ablation_axis(axes[i][j], rows, key, bench)
    return _save(fig, path)


def _bench_rows(data: dict[str, Any]) -> tuple[str, list[dict[str, Any]]]:
    """``(kind, rows)`` with each row as {label, mode, time_ms, peak_mib}."""
    out = []
    if isinstance(data.get("backward"), list):
        for r in data["backward"]:
            time_ms = float(r.get("forward_ms", 0.0)) + float(r.get("backward_ms", 0.0))
            out.append({"label": f"K={r.get('iters', '?')}", "mode": r["mode"],
                        "time_ms": time_ms, "peak_mib": float(r.get("peak_mib", np.nan))})
        return "IHLS layer (forward + backward)", out
    for r in data["rows"]:
        out.append({"label": "train step", "mode": r.get("case", r["backward"]),
                    "time_ms": float(r.get("step_ms", np.nan)),
                    "peak_mib": float(r.get("peak_mib", np.nan))})
    return "training step", out


def plot_implicit_vs_unrolled(bench: Sequence[tuple[Path, dict[str, Any]]], path: Path) -> Path:
    """Peak memory and time bars, implicit vs unrolled, one row of subplots per benchmark
    JSON (``benchmarks/ihls.py``: grouped by iteration count; ``train_step.py``: one group).
    Memory is on a log axis (unrolled grows with the iterations)."""
    fig, axes = _grid(len(bench), 2)
    for i, (src, data) in enumerate(bench):
        kind, rows = _bench_rows(data)
        labels = list(dict.fromkeys(r["label"] for r in rows))
        modes = list(dict.fromkeys(r["mode"] for r in rows))
        x = np.arange(len(labels))
        width = 0.8 / max(len(modes), 1)
        for j, (field, unit) in enumerate((("peak_mib", "peak memory (MiB)"),
                                           ("time_ms", "time (ms)"))):
            ax = axes[i][j]
            for k, mode in enumerate(modes):
                vals = [next((r[field] for r in rows if r["label"] == lab and r["mode"] == mode),
                             np.nan) for lab in labels]
                ax.bar(x + (k - (len(modes) - 1) / 2) * width, vals, width, label=mode)
            ax.set_xticks(x, labels)
            if field == "peak_mib":
                ax.set_yscale("log")
            device = data.get("device", "?")
            ax.set(title=f"{kind} [{src.name}, {device}]", ylabel=unit)
            ax.grid(alpha=0.3, axis="y")
            ax.legend(fontsize=8)
    return _save(fig, path)


def _knob_x(line: KnobLine) -> tuple[list[float], bool]:
    """x positions of the points and whether the axis is logarithmic (positive numbers over
    two decades or more); categorical knobs sit at 0, 1, ..."""
    if not line.numeric:
        return [float(i) for i in range(len(line.points))], False
    xs = [float(p.value) for p in line.points]
    log = min(xs) > 0 and max(xs) / min(xs) >= 100
    return xs, log


def plot_knob(line: KnobLine, path: Path) -> Path:
    """AUC@5 against a knob's value (left) and the training cost (right), one line per
    pipeline and split; error bars are the sample std over seeds where a value has several.
    The default job's value is marked."""
    fig, axes = _grid(1, 2, width=5.5, height=4.0)
    ax, cost_ax = axes[0]
    xs, log = _knob_x(line)
    series = [(f"test {bench}, {pipe}", "-", lambda r, b=bench, q=pipe: r.test_auc(b, q, 5))
              for bench in line.benchmarks for pipe in PIPELINES]
    series += [(f"val, {pipe}", "--", lambda r, q=pipe: r.val_auc(q, 5)) for pipe in PIPELINES]
    for label, style, get in series:
        stats = [p.mean_std(get) for p in line.points]
        if all(np.isnan(m) for m, _ in stats):
            continue
        ax.errorbar(xs, [m for m, _ in stats], yerr=[s for _, s in stats], fmt=style + "o",
                    capsize=3, label=label)
    for twin, (key, unit, color) in enumerate((("step_ms", "step time (ms)", "tab:red"),
                                               ("peak_mib", "peak memory (MiB)", "tab:purple"))):
        target = cost_ax if twin == 0 else cost_ax.twinx()
        stats = [p.mean_std(lambda r, k=key: r.cost(k)) for p in line.points]
        target.errorbar(xs, [m for m, _ in stats], yerr=[s for _, s in stats], fmt="-o",
                        color=color, capsize=3)
        target.set_ylabel(unit, color=color)
    labels = [format_value(line.key, p.value) for p in line.points]
    for a in (ax, cost_ax):
        if log:
            a.set_xscale("log")
            a.minorticks_off()
        a.set_xticks(xs, labels)
        for x, p in zip(xs, line.points):
            if p.is_default:
                a.axvline(x, color="gray", linestyle=":", linewidth=1)
        a.set_xlabel(_XLABEL.get(line.key, line.key))
        a.grid(alpha=0.3)
    ax.set(title=f"{line.knob}: AUC@5 (dotted: default job)", ylabel="AUC@5 (%)")
    cost_ax.set_title(f"{line.knob}: training cost")
    if ax.get_legend_handles_labels()[0]:
        ax.legend(fontsize=7)
    return _save(fig, path)


def plot_all(rows_by: dict[str, list[Record]], bench: Sequence[tuple[Path, dict[str, Any]]],
             out_dir: Path, lines: Sequence[KnobLine] = ()) -> dict[str, Path]:
    """Every plot that the data supports; returns ``{file name: path}``. With ``lines`` (a
    one-at-a-time ablation) each knob gets ``knob_<knob>.png`` and the grid's
    ``ablation_*.png`` (means over runs that differ in other knobs too) are not drawn."""
    written = {}
    if rows_by:
        written["auc_curve.png"] = plot_auc_curve(rows_by, out_dir / "auc_curve.png")
    if lines:
        for line in lines:
            name = f"knob_{line.knob}.png"
            written[name] = plot_knob(line, out_dir / name)
    else:
        for name, keys in ablation_keys(rows_by).items():
            written[name] = plot_ablation(rows_by, keys, out_dir / name)
    if bench:
        written["implicit_vs_unrolled.png"] = plot_implicit_vs_unrolled(
            bench, out_dir / "implicit_vs_unrolled.png")
    return written
