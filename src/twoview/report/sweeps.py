"""Validation sweeps in the report: AUC@5 against a classic estimator's threshold.

A sweep file is the JSON that ``scripts/sweep_threshold.py --out`` writes (the committed ones
are in ``conf/protocol/``): the estimator config, the swept parameter, one row per value
(``value``, ``auc@5``/``auc@10``/``auc@20`` in %, optionally the bootstrap ``auc@5_std``
and ``win_rate``) and the ``chosen`` value. Its pairs are validation pairs, never test pairs.
"""

from __future__ import annotations

import json
import math
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402

__all__ = ["format_sweeps", "is_sweep_json", "load_sweeps", "plot_sweeps"]

SWEEP_KEYS = ("estimator", "param", "split", "num_pairs", "rows", "chosen")


def is_sweep_json(data: Any) -> bool:
    """Whether parsed JSON is a ``scripts/sweep_threshold.py`` record."""
    if not isinstance(data, dict) or any(k not in data for k in SWEEP_KEYS):
        return False
    rows = data["rows"]
    return isinstance(rows, list) and bool(rows) and all(
        isinstance(r, dict) and "value" in r and "auc@5" in r for r in rows)


def load_sweeps(paths: Sequence[str | Path]) -> list[dict[str, Any]]:
    """The sweep records of the given files and of the ``*.json`` in the given directories.

    Raises:
        FileNotFoundError: when a path does not exist.
        ValueError: naming the file, when a file given by name is not a sweep record.
    """
    out = []
    for path in map(Path, paths):
        if path.is_dir():
            for file in sorted(path.glob("*.json")):
                data = json.loads(file.read_text())
                if is_sweep_json(data):
                    out.append({**data, "path": str(file)})
        elif path.is_file():
            data = json.loads(path.read_text())
            if not is_sweep_json(data):
                raise ValueError(f"{path}: not a scripts/sweep_threshold.py record (needs "
                                 f"{', '.join(SWEEP_KEYS)})")
            out.append({**data, "path": str(path)})
        else:
            raise FileNotFoundError(f"no such sweep file or directory: {path}")
    return out


def _title(sweep: dict[str, Any]) -> str:
    preset = f"[{sweep['preset']}]" if sweep.get("preset") else ""
    return f"{sweep['estimator']}: {sweep['param']} on {sweep['split']}{preset}, " \
           f"{sweep['num_pairs']} pairs"


def format_sweeps(sweeps: Sequence[dict[str, Any]]) -> str:
    """Markdown: one table per sweep (AUC@5 ± bootstrap std, AUC@10, win rate), the chosen
    value in bold."""
    lines = ["# Validation sweeps", ""]
    for sweep in sweeps:
        has_std = all("auc@5_std" in r for r in sweep["rows"])
        header = ["value", "AUC@5", "AUC@10", "AUC@20"] + (["wins"] if has_std else [])
        lines += [f"## {_title(sweep)}", "", f"`{sweep.get('command', '')}`", "",
                  "| " + " | ".join(header) + " |", "|" + "---:|" * len(header)]
        for r in sweep["rows"]:
            bold = "**" if r["value"] == sweep["chosen"] else ""
            auc5 = f"{r['auc@5']:.1f}" + (f" ± {r['auc@5_std']:.1f}" if has_std else "")
            cells = [f"{bold}{r['value']:g}{bold}", f"{bold}{auc5}{bold}",
                     f"{r['auc@10']:.1f}", f"{r['auc@20']:.1f}"]
            if has_std:
                cells.append(f"{100 * r['win_rate']:.0f}%")
            lines.append("| " + " | ".join(cells) + " |")
        lines += ["", f"chosen: {sweep['chosen']:g}", ""]
    return "\n".join(lines)


def plot_sweeps(sweeps: Sequence[dict[str, Any]], path: str | Path) -> Path:
    """AUC@5 (%) against the swept value, one subplot per sweep; error bars are the
    bootstrap std when the record has it, the chosen value is marked.

    Raises:
        ValueError: when ``sweeps`` is empty.
    """
    if not sweeps:
        raise ValueError("plot_sweeps: no sweeps")
    path = Path(path)
    n = len(sweeps)
    ncols = min(n, 2)
    nrows = math.ceil(n / ncols)
    fig, axes = plt.subplots(nrows, ncols, figsize=(5.0 * ncols, 3.6 * nrows), squeeze=False)
    for ax, sweep in zip(axes.flat, sweeps):
        rows = sorted(sweep["rows"], key=lambda r: r["value"])
        x = [r["value"] for r in rows]
        y = [r["auc@5"] for r in rows]
        err = [r["auc@5_std"] for r in rows] if all("auc@5_std" in r for r in rows) else None
        ax.errorbar(x, y, yerr=err, marker="o", capsize=3,
                    label="AUC@5" + (" ± bootstrap std" if err else ""))
        for best in (r for r in rows if r["value"] == sweep["chosen"]):
            ax.plot([best["value"]], [best["auc@5"]], "r*", markersize=14,
                    label=f"chosen {best['value']:g}")
        ax.set_xscale("log")
        ax.minorticks_off()
        ax.set_xticks(x)
        ax.set_xticklabels([f"{v:g}" for v in x])
        ax.set_xlabel(sweep["param"])
        ax.set_ylabel("AUC@5 (%)")
        ax.set_title(_title(sweep), fontsize=9)
        ax.grid(alpha=0.3)
        ax.legend(fontsize=8)
    for ax in list(axes.flat)[n:]:
        ax.axis("off")
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path
