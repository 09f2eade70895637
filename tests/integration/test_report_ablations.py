"""python -m twoview.report on a fake one-at-a-time ablation: one table and one plot per
knob, the default job on every line, mean ± std over seeds, no hand edits."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import yaml

from twoview.report import collect, collect_points, knob_lines, main, write_report
from twoview.report import plots as plots_module
from twoview.report.ablations import GRAD_AGREEMENT_KIND

PNG_MAGIC = b"\x89PNG\r\n\x1a\n"
DEFAULT = {"solver": {"p": 0.5, "eps": 1e-6, "max_iters": 100, "backward": "implicit",
                      "unroll_depth": None},
           "model": {"iterations": 2, "use_tau": True}}
# (option, knob, key, value, seed, learned AUC@5 (fraction)); the paper's AUC@5 is half
RUNS = [
    ("default", "default", None, None, 0, 0.60), ("default", "default", None, None, 1, 0.62),
    ("default", "default", None, None, 2, 0.67),
    ("p_0.25", "p", "solver.p", 0.25, 0, 0.50), ("p_1.0", "p", "solver.p", 1.0, 0, 0.55),
    ("eps_1e-8", "eps", "solver.eps", "1e-8", 0, 0.58),  # as YAML writes 1e-8: a string
    ("eps_1e-2", "eps", "solver.eps", 1e-2, 0, 0.40),
    ("backward_unrolled", "backward", "solver.backward", "unrolled", 0, 0.59),
    ("backward_unrolled_truncated", "backward", "solver.backward", "unrolled@5", 0, 0.57),
    ("tau_off", "tau", "model.use_tau", False, 0, 0.30),
]


def _result(estimator: str, auc5: float) -> dict[str, Any]:
    per_pair = [{"id": str(i), "err_R": e, "err_t": e, "time_s": 0.01}
                for i, e in enumerate((1.0, 3.0, None))]
    return {"benchmark": "synthetic_hard", "estimator": estimator, "n_pairs": 3,
            "auc@5": auc5, "auc@10": auc5 + 0.1, "auc@20": auc5 + 0.2, "median_error": 3.0,
            "failures": 1, "per_pair": per_pair}


def _config(key: str | None, value: Any) -> dict[str, Any]:
    cfg = json.loads(json.dumps(DEFAULT))
    if key is not None:
        section, name = key.split(".")
        cfg[section][name] = "unrolled" if str(value).startswith("unrolled") else value
        if value == "unrolled@5":
            cfg["solver"]["unroll_depth"] = 5
    return cfg


def _fake_study(root: Path, *, summary: bool = True) -> Path:
    for option, knob, key, value, seed, auc5 in RUNS:
        run = root / f"{option}_seed{seed}"
        (run / ".hydra").mkdir(parents=True)
        cfg = {**_config(key, value), "seed": seed,
               "ablation": {"knob": knob, "key": key, "value": value}}
        (run / "config_resolved.yaml").write_text(yaml.safe_dump(cfg))
        (run / ".hydra" / "overrides.yaml").write_text(yaml.safe_dump(
            [f"+ablation={option}", f"seed={seed}", "hparams_search=ihls_ablation_1d"]))
        bench = run / "final_eval" / "synthetic_hard"
        bench.mkdir(parents=True)
        (bench / "learned.json").write_text(json.dumps(_result("learned", auc5)))
        (bench / "learned@paper.json").write_text(json.dumps(
            _result("learned@paper", auc5 / 2)))
        if summary:
            (run / "run_summary.json").write_text(json.dumps({
                "epoch": 3, "val": {"val/auc@5": auc5 + 0.01, "val/auc@10": 0.7,
                                    "val/auc@20": 0.8, "val/head_auc@5": auc5 / 3,
                                    "val/head_auc@10": 0.5, "val/head_auc@20": 0.6},
                "cost": {"step_ms": 100.0 + seed, "peak_mib": 5.0 + 10 * (key == "solver.backward"),
                         "train_solver_iters": 20.0}}))
    (root / "grad_agreement.json").write_text(json.dumps({
        "kind": GRAD_AGREEMENT_KIND, "reference": "default", "command": "python g.py",
        "variants": [{"variant": "backward_unrolled", "settings": "converged",
                      "cosine": 0.9999987, "rel_error": 1.8e-6, "norm_ratio": 1.0,
                      "cosine/head.g_init": 1.0, "cosine/head.g_ref": 0.99999,
                      "loss": 1.48, "solver_iters": 143.0, "frac_converged": 1.0}]}))
    return root


def _table(md: str, knob: str) -> list[list[str]]:
    block = md.split(f"## {knob} (")[1].split("\n## ")[0]
    return [[c.strip() for c in line.strip("|").split("|")]
            for line in block.splitlines() if line.startswith("| ") and "---" not in line][1:]


def test_one_table_and_plot_per_knob(tmp_path: Path) -> None:
    root = _fake_study(tmp_path / "study")
    written = write_report(root)
    out = root / "report"
    for knob in ("p", "eps", "backward", "tau"):
        name = f"knob_{knob}.png"
        assert name in written and (out / name).read_bytes()[:8] == PNG_MAGIC, name
    assert not list(out.glob("ablation_*.png"))  # no grid means over mixed runs
    md = (out / "ablations.md").read_text()
    p_rows = _table(md, "p")
    assert [r[0] for r in p_rows] == ["0.25", "**0.5** (default)", "1"]
    default = p_rows[1]
    assert default[1] == "0,1,2"
    aucs = [60.0, 62.0, 67.0]
    expected = f"{np.mean(aucs):.1f} ± {np.std(aucs, ddof=1):.1f}"
    assert default[2].split(" / ")[0] == expected  # test, deployed
    halves = [a / 2 for a in aucs]
    assert default[3].split(" / ")[0] == f"{np.mean(halves):.1f} ± {np.std(halves, ddof=1):.1f}"
    assert p_rows[0][1:4] == ["0", "50.0 / 60.0 / 70.0", "25.0 / 35.0 / 45.0"]
    assert p_rows[0][4].startswith("51.0 / 70.0") and p_rows[0][5].startswith("16.7 / 50.0")
    assert default[6] == "101 ± 1"  # step ms over the seeds
    # the default sits on every line at the default job's value; others in value order
    assert [r[0] for r in _table(md, "eps")] == ["1e-08", "**1e-06** (default)", "0.01"]
    assert [r[0] for r in _table(md, "backward")] == [
        "**implicit** (default)", "unrolled", "unrolled@5"]
    assert [r[0] for r in _table(md, "tau")] == ["**True** (default)", "False"]
    grad = (out / "grad_agreement.md").read_text()
    assert "| backward_unrolled (converged) | 0.999999 | 0.000002 |" in grad
    # the usual tables still list every run; the truncated unroll has a label of its own
    results = (out / "results.md").read_text()
    assert "depth=5" in results and "seeds.md" in written


def test_error_bars_are_the_seed_std(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    root = _fake_study(tmp_path / "study")
    records, _ = collect(root)
    lines = {line.knob: line for line in knob_lines(collect_points(root, records))}
    calls: list[tuple[str, list, list]] = []
    original = plots_module.plt.Axes.errorbar

    def spy(self, x, y, yerr=None, **kw):
        calls.append((kw.get("label"), list(y), list(yerr)))
        return original(self, x, y, yerr=yerr, **kw)

    monkeypatch.setattr(plots_module.plt.Axes, "errorbar", spy)
    plots_module.plot_knob(lines["p"], tmp_path / "p.png")
    label, y, yerr = next(c for c in calls if c[0] == "test synthetic_hard, deployed")
    assert y == pytest.approx([50.0, np.mean([60.0, 62.0, 67.0]), 55.0])
    assert yerr == pytest.approx([0.0, np.std([60.0, 62.0, 67.0], ddof=1), 0.0])
    assert {c[0] for c in calls} >= {"test synthetic_hard, paper", "val, deployed",
                                     "val, paper"}


def test_missing_summaries_and_no_study(tmp_path: Path) -> None:
    root = _fake_study(tmp_path / "study", summary=False)
    assert main([str(root), "--out", str(tmp_path / "r")]) == 0
    rows = _table((tmp_path / "r" / "ablations.md").read_text(), "p")
    assert rows[0][4] == "n/a / n/a / n/a" and rows[0][6] == "n/a"
    # a plain multirun (no ablation label) writes no ablation outputs
    plain = tmp_path / "plain" / "0"
    (plain / "final_eval" / "synthetic_hard").mkdir(parents=True)
    (plain / "config_resolved.yaml").write_text(yaml.safe_dump(DEFAULT))
    (plain / "final_eval" / "synthetic_hard" / "learned.json").write_text(
        json.dumps(_result("learned", 0.5)))
    written = write_report(tmp_path / "plain")
    assert "ablations.md" not in written and not any(n.startswith("knob_") for n in written)
