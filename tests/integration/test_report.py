"""python -m twoview.report on a fake multirun, and on a real tiny train.py multirun; the
ablation sweep config composes."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest
import yaml
from hydra import compose, initialize_config_dir
from hydra.core.global_hydra import GlobalHydra
from optional_extras import needs_extra

from twoview.report import collect, main, write_report

ROOT = Path(__file__).resolve().parents[2]
CONF = ROOT / "conf"
PNG_MAGIC = b"\x89PNG\r\n\x1a\n"
TINY_DATA = [
    "data.train.num_pairs=8", "data.val.num_pairs=4", "data.batch_size=4",
    "data.train.num_matches=[64,96]", "data.train.max_matches=96",
    "data.val.num_matches=[64,96]", "data.val.max_matches=96",
]
# (p, M) of the 4 fake runs and the AUC@5/10/20 (fractions) of their learned result
GRID = [(0.25, 0, (0.1234, 0.2345, 0.3456)), (0.25, 2, (0.4111, 0.5222, 0.6333)),
        (0.5, 0, (0.1500, 0.2500, 0.3500)), (0.5, 2, (0.4567, 0.5678, 0.6789))]
RANSAC_AUC = (0.3153, 0.4671, 0.6138)


def _result(estimator: str, auc: tuple[float, float, float], *, errors=(1.0, 3.0, None),
            benchmark: str = "synthetic_easy") -> dict:
    per_pair = [{"id": str(i), "err_R": e, "err_t": e, "time_s": 0.01}
                for i, e in enumerate(errors)]
    return {"benchmark": benchmark, "estimator": estimator, "n_pairs": len(per_pair),
            "auc@5": auc[0], "auc@10": auc[1], "auc@20": auc[2], "median_error": 3.0,
            "failures": sum(e is None for e in errors), "per_pair": per_pair}


def _write(path: Path, data: dict) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(data))


def _fake_multirun(root: Path) -> Path:
    for num, (p, m, auc) in enumerate(GRID):
        run = root / str(num)
        cfg = {"solver": {"p": p, "eps": 1e-6, "max_iters": 100, "backward": "implicit"},
               "model": {"iterations": m, "use_tau": True}}
        (run / ".hydra").mkdir(parents=True)
        (run / "config_resolved.yaml").write_text(yaml.safe_dump(cfg))
        (run / ".hydra" / "overrides.yaml").write_text(
            yaml.safe_dump([f"solver.p={p}", f"model.iterations={m}", "trainer.max_epochs=1"]))
        _write(run / "final_eval" / "synthetic_easy" / "learned.json", _result("learned", auc))
        # every run evaluates ransac again, with identical errors (different timings)
        _write(run / "final_eval" / "synthetic_easy" / "ransac.json",
               _result("ransac", RANSAC_AUC, errors=(2.0, 40.0, None)))
        (run / "final_eval" / "table.md").write_text("| not json |\n")
        (run / "csv" / "version_0").mkdir(parents=True)
        (run / "csv" / "version_0" / "hparams.yaml").write_text("lr: 0.001\n")
    _write(root / "eval" / "results.json",
           _result("magsac", (0.3915, 0.5378, 0.67), benchmark="synthetic_hard"))
    _write(root / "bench" / "train_step.json", {"device": "cpu", "rows": [
        {"backward": "implicit", "step_ms": 10.0, "peak_mib": 5.0},
        {"backward": "unrolled", "step_ms": 30.0, "peak_mib": 80.0}]})
    return root


def _is_png(path: Path) -> bool:
    data = path.read_bytes()
    return len(data) > 1000 and data[:8] == PNG_MAGIC


def test_fake_multirun_tables_and_plots(tmp_path: Path) -> None:
    root = _fake_multirun(tmp_path / "multirun")
    written = write_report(root)
    out = root / "report"
    md = (out / "results.md").read_text()
    tex = (out / "results.tex").read_text()
    for p, m, auc in GRID:
        label = f"learned (p={p:g}, M={m})"
        row = next(line for line in md.splitlines() if f"| {label} |" in line)
        assert [f"{100 * a:.2f}" for a in auc] == [c.strip() for c in row.split("|")[3:6]]
        tex_row = next(line for line in tex.splitlines() if label in line)
        assert all(f"{100 * a:.2f}" in tex_row for a in auc)
    ransac_rows = [line for line in md.splitlines() if "| ransac |" in line]
    assert len(ransac_rows) == 1 and "| classic | ransac | 31.53 | 46.71 | 61.38 | 3 | 1 |" \
        in ransac_rows[0]
    assert "## synthetic_easy" in md and "## synthetic_hard" in md and "| magsac |" in md
    assert md.index("| classic |") < md.index("| learned |")
    assert "\\toprule" in tex and "\\midrule" in tex and "\\bottomrule" in tex
    assert tex.count("\\begin{tabular}") == 2 and "\\textbf{45.67}" in tex
    for name in ("auc_curve.png", "ablation_p.png", "ablation_iters.png",
                 "implicit_vs_unrolled.png"):
        assert name in written and _is_png(out / name), name
    assert not (out / "ablation_eps.png").exists()  # eps does not vary
    assert len(collect(root)[0]) == 9  # 4 x (learned + ransac) + magsac


def test_bench_file_option_and_missing_field(tmp_path: Path) -> None:
    root = _fake_multirun(tmp_path / "multirun")
    bench = root / "bench" / "train_step.json"
    moved = tmp_path / "ihls.json"
    moved.write_text(json.dumps({"device": "cpu", "backward": [
        {"mode": m, "iters": k, "forward_ms": 1.0, "backward_ms": 2.0, "peak_mib": 3.0 * k}
        for m in ("implicit", "unrolled") for k in (5, 20)]}))
    bench.unlink()
    out = tmp_path / "out"
    assert "implicit_vs_unrolled.png" not in write_report(root, out)
    assert _is_png(write_report(root, out, bench=[moved])["implicit_vs_unrolled.png"])

    bad = root / "2" / "final_eval" / "synthetic_easy" / "learned.json"
    data = json.loads(bad.read_text())
    del data["auc@10"]
    bad.write_text(json.dumps(data))
    with pytest.raises(ValueError, match=r"learned\.json.*'auc@10'"):
        write_report(root, out)


def test_cli_exit_codes(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    root = _fake_multirun(tmp_path / "multirun")
    assert main([str(root), "--out", str(tmp_path / "r")]) == 0
    assert (tmp_path / "r" / "results.md").exists()
    bad = root / "eval" / "results.json"
    data = json.loads(bad.read_text())
    del data["per_pair"][1]["err_t"]
    bad.write_text(json.dumps(data))
    capsys.readouterr()
    assert main([str(root)]) == 1
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and str(bad) in err[0] and "'err_t'" in err[0]
    assert main([str(tmp_path / "empty_does_not_exist")]) == 1


@pytest.mark.parametrize("combo", [
    ["solver.p=0.25", "solver.eps=1e-8", "solver.max_iters=5", "model.iterations=0",
     "solver.backward=implicit"],
    ["solver.p=1.0", "solver.eps=1e-4", "solver.max_iters=100", "model.iterations=3",
     "solver.backward=unrolled"],
])
def test_ablation_sweep_composes(combo: list[str]) -> None:
    GlobalHydra.instance().clear()
    with initialize_config_dir(config_dir=str(CONF), version_base="1.3"):
        cfg = compose("train", overrides=["hparams_search=ihls_ablation", *combo],
                      return_hydra_config=True)
    params = cfg.hydra.sweeper.params
    grid = {k: str(v).split(",") for k, v in params.items()}
    assert grid == {"solver.p": ["0.25", "0.5", "0.75", "1.0"],
                    "solver.eps": ["1e-8", "1e-6", "1e-4"], "solver.max_iters": ["5", "20", "100"],
                    "model.iterations": ["0", "1", "2", "3"],
                    "solver.backward": ["implicit", "unrolled"]}
    assert cfg.optimized_metric == "val/auc@5"
    for item in combo:
        key, value = item.split("=")
        section, name = key.split(".")
        assert str(cfg[section][name]) == value or float(cfg[section][name]) == float(value)
    from hydra.utils import instantiate

    model = instantiate(cfg.model)
    assert model.iterations == cfg.model.iterations


def test_every_grid_value_instantiates() -> None:
    from hydra.utils import instantiate

    GlobalHydra.instance().clear()
    with initialize_config_dir(config_dir=str(CONF), version_base="1.3"):
        grid = compose("train", overrides=["hparams_search=ihls_ablation"],
                       return_hydra_config=True).hydra.sweeper.params
        for key, values in grid.items():
            for value in str(values).split(","):
                cfg = compose("train", overrides=[f"{key}={value}"])
                model = instantiate(cfg.model)
                assert model.iterations == cfg.model.iterations


@pytest.mark.slow  # a subprocess or training run of more than 10 s
def test_real_multirun_report(tmp_path: Path) -> None:
    sweep = tmp_path / "sweep"
    env = dict(os.environ, WANDB_MODE="offline", HYDRA_FULL_ERROR="0", OMP_NUM_THREADS="1")
    proc = subprocess.run(
        [sys.executable, "train.py", "-m", "solver.p=0.25,0.5", "model.iterations=0,1",
         "trainer.max_epochs=1", "final_eval.max_pairs=2", "final_eval.benchmarks=[synthetic_easy]",
         "final_eval.estimators=[learned]", *TINY_DATA, f"hydra.sweep.dir={sweep}"],
        cwd=ROOT, env=env, text=True, capture_output=True, timeout=240)
    assert proc.returncode == 0, proc.stderr[-3000:]
    records, _ = collect(sweep)
    assert len(records) == 4
    proc = subprocess.run([sys.executable, "-m", "twoview.report", str(sweep)], cwd=ROOT,
                          env=env, text=True, capture_output=True, timeout=120)
    assert proc.returncode == 0, proc.stderr[-3000:]
    out = sweep / "report"
    md = (out / "results.md").read_text()
    for label in ("learned (p=0.25, M=0)", "learned (p=0.25, M=1)", "learned (p=0.5, M=0)",
                  "learned (p=0.5, M=1)"):
        assert f"| {label} |" in md
    assert "\\toprule" in (out / "results.tex").read_text()
    for name in ("auc_curve.png", "ablation_p.png", "ablation_iters.png"):
        assert _is_png(out / name), name


@needs_extra("optuna")
def test_optuna_search_composes() -> None:
    GlobalHydra.instance().clear()
    with initialize_config_dir(config_dir=str(CONF), version_base="1.3"):
        cfg = compose("train", overrides=["hparams_search=ihls_optuna"], return_hydra_config=True)
    assert cfg.hydra.sweeper.direction == "maximize"
    assert set(cfg.hydra.sweeper.params) == {"solver.p", "solver.eps", "solver.max_iters",
                                             "model.iterations", "solver.backward"}
