"""python -m twoview.report: mean ± std over training seeds, and AUC@5 against threshold from
the validation sweeps."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
import yaml

from twoview.report import collect, main, write_report
from twoview.report.seeds import aggregate_seeds, mean_std, run_seed

PNG_MAGIC = b"\x89PNG\r\n\x1a\n"
CONF = Path(__file__).resolve().parents[2] / "conf"


def _result(estimator: str, benchmark: str, errors: list[float | None]) -> dict:
    from twoview.metrics import pose_auc

    auc = pose_auc([float("inf") if e is None else e for e in errors])
    return {"benchmark": benchmark, "estimator": estimator, "n_pairs": len(errors),
            "auc@5": auc[5], "auc@10": auc[10], "auc@20": auc[20], "median_error": 1.0,
            "failures": sum(e is None for e in errors),
            "per_pair": [{"id": str(i), "err_R": e, "err_t": e, "time_s": 0.01}
                         for i, e in enumerate(errors)]}


def _seed_multirun(root: Path) -> dict[int, list[float]]:
    """python train.py -m seed=0,1,2: learned differs per seed, ransac does not."""
    learned = {0: [0.5, 1.0, 2.0, 4.0], 1: [0.5, 1.5, 2.5, 6.0], 2: [0.2, 1.0, 3.0, None]}
    for job, seed in enumerate(learned):
        run = root / str(job)
        (run / ".hydra").mkdir(parents=True)
        (run / "config_resolved.yaml").write_text(yaml.safe_dump(
            {"seed": seed, "solver": {"p": 0.5}, "model": {"iterations": 2}}))
        (run / ".hydra" / "overrides.yaml").write_text(yaml.safe_dump([f"seed={seed}"]))
        for est, errors in (("learned", learned[seed]), ("ransac", [1.0, 2.0, 30.0, None])):
            path = run / "final_eval" / "synthetic_hard" / f"{est}.json"
            path.parent.mkdir(parents=True, exist_ok=True)
            path.write_text(json.dumps(_result(est, "synthetic_hard", errors)))
    return learned


def test_mean_std_format() -> None:
    assert mean_std([80.0, 82.0, 81.6]) == "81.2 ± 1.1"
    assert mean_std([81.23]) == "81.2"
    with pytest.raises(ValueError, match="no values"):
        mean_std([])


def test_seeds_are_aggregated_per_estimator(tmp_path: Path,
                                            capsys: pytest.CaptureFixture) -> None:
    _seed_multirun(tmp_path)
    records, _ = collect(tmp_path)
    assert sorted(run_seed(r.run_dir) for r in records) == [0, 0, 1, 1, 2, 2]
    (rows,) = aggregate_seeds(records).values()
    assert [r.label for r in rows] == ["ransac", "learned"]
    ransac, learned = rows
    assert ransac.seeds == learned.seeds == [0, 1, 2]
    aucs = [r.auc[5] for r in records if r.estimator == "learned"]
    assert len(set(aucs)) == 3 and learned.cells()[1] == mean_std(aucs)
    assert learned.cells()[1].startswith(f"{sum(aucs) / 3:.1f} ± ")
    assert ransac.cells()[1].endswith("± 0.0")  # deterministic: no spread over seeds
    assert main([str(tmp_path)]) == 0
    out = capsys.readouterr().out
    text = (tmp_path / "report" / "seeds.md").read_text()
    assert text in out and f"| learned | 0,1,2 | {learned.cells()[1]} |" in text


def test_runs_of_one_seed_write_no_seed_table(tmp_path: Path) -> None:
    _seed_multirun(tmp_path)
    for job in ("1", "2"):
        for path in (tmp_path / job).rglob("*.json"):
            path.unlink()
    assert "seeds.md" not in write_report(tmp_path)


def _sweep(name: str, chosen: float) -> dict:
    rows = [{"value": v, "auc@5": a, "auc@10": a + 5, "auc@20": a + 9, "auc@5_std": 2.0,
             "win_rate": w} for v, a, w in ((0.5, 60.0, 0.1), (1.0, 70.0, 0.7), (2.0, 65.0, 0.2))]
    return {"estimator": name, "param": "threshold_px", "split": "val",
            "preset": "synthetic_hard", "num_pairs": 200, "seed": 0, "command": "python ...",
            "rule": "...", "bootstrap": 1000, "rows": rows, "chosen": chosen}


def test_threshold_plot_from_sweep_files(tmp_path: Path) -> None:
    sweeps = tmp_path / "sweeps"
    sweeps.mkdir()
    for name in ("ransac", "poselib", "magsac_px"):
        (sweeps / f"{name}.json").write_text(json.dumps(_sweep(name, 1.0)))
    (sweeps / "other.json").write_text(json.dumps({"not": "a sweep"}))
    written = write_report(sweeps, out=tmp_path / "out")
    assert set(written) == {"sweeps.md", "threshold_sweeps.png"}  # no results: sweeps only
    assert written["threshold_sweeps.png"].read_bytes()[:8] == PNG_MAGIC
    text = written["sweeps.md"].read_text()
    assert text.count("## ") == 3 and "| **1** | **70.0 ± 2.0** | 75.0 | 79.0 | 70% |" in text
    with pytest.raises(ValueError, match="not a scripts/sweep_threshold.py record"):
        write_report(sweeps, out=tmp_path / "out", sweeps=[sweeps / "other.json"])


def test_sweeps_join_a_results_report(tmp_path: Path) -> None:
    _seed_multirun(tmp_path / "runs")
    sweep = tmp_path / "poselib.json"
    sweep.write_text(json.dumps(_sweep("poselib", 2.0)))
    assert main([str(tmp_path / "runs"), "--sweeps", str(sweep)]) == 0
    report = tmp_path / "runs" / "report"
    assert (report / "threshold_sweeps.png").exists() and (report / "results.md").exists()
    assert "| **2** | **65.0 ± 2.0** |" in (report / "sweeps.md").read_text()
    assert main([str(tmp_path / "runs"), "--sweeps", str(tmp_path / "missing")]) == 1


def test_the_committed_sweeps_draw(tmp_path: Path) -> None:
    written = write_report(CONF / "protocol", out=tmp_path)
    text = written["sweeps.md"].read_text()
    assert all(f"## {name}: " in text for name in ("ransac", "magsac_px", "poselib", "ihls"))
