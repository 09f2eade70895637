"""Smoke tests: every script in benchmarks/ runs with --quick, prints its tables and writes
its JSON, so none of them can rot unnoticed."""

from __future__ import annotations

import json
import os
import statistics
import subprocess
import sys
from pathlib import Path

import pytest
import torch

ROOT = Path(__file__).resolve().parents[2]
SCRIPTS = sorted(p.name for p in (ROOT / "benchmarks").glob("*.py")
                 if "__main__" in p.read_text())


def _quick(script: str, out: Path) -> subprocess.CompletedProcess:
    return subprocess.run(
        [sys.executable, f"benchmarks/{script}", "--quick", "--out", str(out)],
        cwd=ROOT, capture_output=True, text=True, timeout=300,
        env={**os.environ, "OMP_NUM_THREADS": "1"},
    )


def test_every_benchmark_script_has_a_smoke_test():
    assert SCRIPTS == ["estimators.py", "grad_agreement.py", "ihls.py", "inlier_oracle.py",
                       "sampler_seeds.py", "train_step.py"], \
        f"add a --quick test for {SCRIPTS}"


def test_estimators_benchmark_quick(tmp_path):
    out = tmp_path / "estimators.json"
    proc = _quick("estimators.py", out)
    assert proc.returncode == 0, proc.stderr[-2000:]
    assert "## Estimators on the first 8 pairs of synthetic_hard" in proc.stdout
    report = json.loads(out.read_text())
    names = [row["estimator"] for row in report["rows"]]
    assert report["variants"] == ["learned_fast"]
    fast_row = "learned_fast (batched)"
    assert names == ["learned (batched)", "learned (1 at a time)", fast_row, "magsac_px",
                     "poselib", "ransac"]
    # every row is built from its config, as eval.py builds it (PoseLib at its 2 px)
    settings = {row["estimator"]: row.get("settings", {}) for row in report["rows"]}
    assert settings["poselib"]["threshold_px"] == 2.0
    assert settings["learned (batched)"]["start"] == "poselib"
    assert settings[fast_row]["schedule"] == ["pose", "pose"]
    assert settings["learned (batched)"]["schedule"] == ["ihls", "pose", "pose", "pose", "pose"]
    assert all(row["n_pairs"] == 8 and row["ms_per_pair"] > 0 for row in report["rows"])
    assert set(report["ratios"]) == {f"{row} / {ref}" for ref in ("magsac_px", "poselib")
                                     for row in ("learned (batched)", fast_row)}


def test_grad_agreement_benchmark_quick(tmp_path):
    """Both solver settings; solved to convergence, unrolling gives the implicit gradient."""
    out = tmp_path / "grad_agreement.json"
    proc = _quick("grad_agreement.py", out)
    assert proc.returncode == 0, proc.stderr[-2000:]
    assert "## Gradient agreement with default (implicit)" in proc.stdout
    report = json.loads(out.read_text())
    assert report["kind"] == "twoview.grad_agreement" and report["reference"] == "default"
    rows = {(r["variant"], r["settings"]): r for r in report["variants"]}
    assert set(rows) == {(v, s) for v in ("default", "backward_unrolled",
                                          "backward_unrolled_truncated")
                         for s in ("job", "converged")}
    assert rows["default", "job"]["cosine"] == pytest.approx(1.0)
    assert rows["backward_unrolled", "converged"]["rel_error"] < 1e-3


def test_ihls_benchmark_quick(tmp_path):
    out = tmp_path / "ihls.json"
    proc = _quick("ihls.py", out)
    assert proc.returncode == 0, proc.stderr[-2000:]
    for title in ("## Implicit vs unrolled", "## Throughput", "## Machine limit", "## Goals"):
        assert title in proc.stdout
    report = json.loads(out.read_text())
    methods = {row["method"] for row in report["throughput"]}
    assert {"IHLS dense Gram (LSQ start)", "IHLS structured Gram (LSQ start)"} <= methods
    assert all(row["pairs_per_s"] > 0 for row in report["throughput"])


def test_train_step_benchmark_quick(tmp_path):
    out = tmp_path / "train_step.json"
    proc = _quick("train_step.py", out)
    assert proc.returncode == 0, proc.stderr[-2000:]
    assert "## Train step" in proc.stdout
    rows = json.loads(out.read_text())["rows"]
    assert [row["case"] for row in rows] == ["default", "backward_unrolled", "dfe"]
    assert [row["backward"] for row in rows] == ["implicit", "unrolled", "bptt"]
    assert all(row["step_ms"] > 0 for row in rows)
    assert rows[0]["vs_first"] == 1.0


def test_train_step_unknown_case_is_one_line(tmp_path):
    proc = subprocess.run(
        [sys.executable, "benchmarks/train_step.py", "--cases", "default", "p_0.3",
         "--quick", "--out", str(tmp_path / "x.json")],
        cwd=ROOT, capture_output=True, text=True, timeout=120)
    assert proc.returncode != 0
    assert "unknown case 'p_0.3'" in proc.stderr and "Traceback" not in proc.stderr
    assert not (tmp_path / "x.json").exists()


@pytest.mark.skipif(torch.cuda.is_available(), reason="CUDA is available here")
@pytest.mark.parametrize("script", SCRIPTS)
def test_device_cuda_without_cuda_is_one_line(script: str, tmp_path):
    proc = subprocess.run(
        [sys.executable, f"benchmarks/{script}", "--device", "cuda", "--quick",
         "--out", str(tmp_path / "x.json")],
        cwd=ROOT, capture_output=True, text=True, timeout=120,
    )
    assert proc.returncode != 0
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and "CUDA is not available" in lines[0], proc.stderr[-2000:]
    assert not (tmp_path / "x.json").exists()


def test_inlier_oracle_quick(tmp_path):
    """Both runs on the same pairs, each row's gain is the difference of its two AUC@5."""
    out = tmp_path / "oracle.json"
    proc = _quick("inlier_oracle.py", out)
    assert proc.returncode == 0, proc.stderr[-2000:]
    assert "## true inliers only: the first 8 pairs of synthetic_hard" in proc.stdout
    report = json.loads(out.read_text())
    assert set(report["auc5_gain"]) == {"magsac_px", "poselib"}
    for label in ("all matches", "true inliers only"):
        assert [r["estimator"] for r in report["rows"][label]] == ["magsac_px", "poselib"]
        assert all(r["n_pairs"] == 8 for r in report["rows"][label])
    for i, name in enumerate(("magsac_px", "poselib")):
        auc = [report["rows"][label][i]["auc@5"] for label in ("all matches", "true inliers only")]
        assert report["auc5_gain"][name] == pytest.approx(100 * (auc[1] - auc[0]))
        assert auc[0] != auc[1]  # the oracle run did see other matches


def test_inlier_oracle_needs_labels_and_a_checkpoint(monkeypatch):
    mod = _script_module(monkeypatch)
    pair = {"mask": torch.tensor([True, True, False]), "is_inlier": torch.tensor([1, 0, 1]),
            "pair_id": "p"}
    assert mod.inliers_only(pair)["mask"].tolist() == [True, False, False]
    with pytest.raises(ValueError, match="pair p: no is_inlier labels"):
        mod.inliers_only({"mask": pair["mask"], "pair_id": "p"})
    with pytest.raises(SystemExit):
        mod.main(["--estimators", "learned"])


def _script_module(monkeypatch, script: str = "inlier_oracle.py"):
    """A benchmarks/ script imported as a module, with benchmarks/ on the path as when it
    runs as a script."""
    import importlib.util

    monkeypatch.syspath_prepend(str(ROOT / "benchmarks"))
    spec = importlib.util.spec_from_file_location(Path(script).stem,
                                                  ROOT / "benchmarks" / script)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def test_inlier_oracle_labels_unlabelled_pairs_by_the_gt_pose(monkeypatch):
    from twoview.data import SyntheticTwoView

    mod = _script_module(monkeypatch)
    item = SyntheticTwoView("synthetic_easy", seed=0, num_pairs=1)[0]
    x1 = item["x1_gt"].clone()
    x1[:5, 1] += 30.0  # 5 matches far off their epipolar lines (the rest exact)
    pair = {"x0": item["x0_gt"], "x1": x1, "mask": torch.ones(len(x1), dtype=torch.bool),
            "K0": item["K0"], "K1": item["K1"], "T_0to1": item["T_0to1"]}
    kept = mod.inliers_only(pair, epipolar_px=2.0)["mask"]
    assert kept[5:].all() and not kept[:5].any()
    assert pair["mask"].all()  # the input pair is left as it was


REAL = ROOT.parent / "shared" / "data" / "real_pairs" / "strecha_dev"


@pytest.mark.slow
@pytest.mark.skipif(not REAL.is_dir(), reason=f"real pairs not found at {REAL}")
def test_inlier_oracle_on_an_image_benchmark_of_eval(tmp_path):
    out = tmp_path / "oracle.json"
    proc = subprocess.run(
        [sys.executable, "benchmarks/inlier_oracle.py", "--eval",
         f"benchmark=pairs data.root={REAL} matcher=sift data.match_cache=null",
         "--epipolar-px", "2", "--num-pairs", "2", "--estimators", "poselib", "--out", str(out)],
        cwd=ROOT, capture_output=True, text=True, timeout=300,
        env={**os.environ, "OMP_NUM_THREADS": "1"})
    assert proc.returncode == 0, proc.stderr[-2000:]
    report = json.loads(out.read_text())
    assert report["epipolar_px"] == 2.0 and 0.3 < report["median_inlier_share"] < 1.0
    assert [r["n_pairs"] for r in report["rows"]["true inliers only"]] == [2]


def test_inlier_oracle_set_overrides_a_rows_config(monkeypatch, tmp_path):
    mod = _script_module(monkeypatch)
    assert mod.parse_overrides(["poselib.threshold_px=1", "poselib.seed=3"], ["poselib"]) == {
        "poselib": {"threshold_px": 1, "seed": 3}}
    with pytest.raises(ValueError, match="'ransac' is not one of --estimators"):
        mod.parse_overrides(["ransac.threshold_px=1"], ["poselib"])
    with pytest.raises(ValueError, match="expected NAME.KEY=VALUE"):
        mod.parse_overrides(["threshold_px=1"], ["poselib"])
    with pytest.raises(SystemExit):  # a key the row's config lacks
        mod.main(["--quick", "--estimators", "poselib", "--set", "poselib.thresh=1",
                  "--out", str(tmp_path / "x.json")])
    assert not (tmp_path / "x.json").exists()


def test_inlier_oracle_far_px_removes_only_the_far_outliers(monkeypatch):
    mod = _script_module(monkeypatch)
    K = torch.tensor([[100.0, 0, 50], [0, 100.0, 50], [0, 0, 1]])
    T = torch.eye(4)
    T[0, 3] = 1.0  # pure x-translation: epipolar lines are the rows y = const
    x0 = torch.tensor([[10.0, 10], [20, 20], [30, 30], [40, 40], [5, 5]])
    x1 = x0 + torch.tensor([[5.0, 0], [3, 0.5], [4, 6], [2, 0], [1, 0]])
    pair = {"x0": x0, "x1": x1, "K0": K, "K1": K, "T_0to1": T, "pair_id": "p",
            "mask": torch.tensor([True, True, True, True, False]),
            "is_inlier": torch.tensor([True, False, False, False, True])}
    # match 1 is 0.5 px off its epipolar line (kept), match 2 is 6 px off (removed), match 3
    # lies on its line (kept), match 4 is padding (stays out)
    assert mod.far_outliers_removed(pair, 2.0)["mask"].tolist() == [True, True, False, True,
                                                                      False]
    with pytest.raises(ValueError, match="pair p: no is_inlier labels, --far-px needs them"):
        mod.far_outliers_removed({k: v for k, v in pair.items() if k != "is_inlier"}, 2.0)


def test_sampler_seeds_quick(tmp_path):
    """One row per estimator, one AUC per seed, and the mean and std of those."""
    out = tmp_path / "seeds.json"
    proc = _quick("sampler_seeds.py", out)
    assert proc.returncode == 0, proc.stderr[-2000:]
    assert "## Sampler seeds 0, 1, 2: the first 8 pairs of synthetic_hard" in proc.stdout
    report = json.loads(out.read_text())
    (row,) = report["rows"]
    assert row["estimator"] == "poselib" and row["seeds"] == [0, 1, 2]
    auc5 = row["auc_per_seed"]["auc@5"]
    assert len(auc5) == 3 and len(set(auc5)) > 1  # the seeds did draw other samples
    assert row["mean"]["auc@5"] == pytest.approx(sum(auc5) / 3)
    assert row["std"]["auc@5"] == pytest.approx(statistics.stdev(auc5))


@pytest.mark.parametrize("name", ["learned", "learned_fast"])
def test_sampler_seed_of_a_learned_row_is_its_starts(monkeypatch, name):
    from twoview.runner import build_estimator, estimator_config

    mod = _script_module(monkeypatch, "sampler_seeds.py")
    cfg = estimator_config(name)
    cfg.ckpt = "pretrained:sift"
    est = build_estimator(mod.seeded_config(name, cfg, 3))
    default = build_estimator(cfg)
    assert type(est.start_module) is type(default.start_module)
    assert est.start_module.seed == 3 and default.start_module.seed == 0
    # only the seed changed: every other setting of the start is its default
    def settings(module):
        return {k: v for k, v in vars(module).items() if not k.startswith("_") and k != "seed"}
    assert settings(est.start_module) == settings(default.start_module)
    assert "threshold_px" in settings(est.start_module)
    assert est.schedule == default.schedule


def test_sampler_seeds_refuses_rows_without_a_seed(monkeypatch):
    from twoview.errors import UsageError
    from twoview.runner import estimator_config

    mod = _script_module(monkeypatch, "sampler_seeds.py")
    with pytest.raises(UsageError, match="magsac_px: no sampler seed"):
        mod.seeded_config("magsac_px", estimator_config("magsac_px"), 1)
    cfg = estimator_config("learned", {"start": "eight_point"})
    with pytest.raises(UsageError, match="start 'eight_point' has no sampler seed"):
        mod.seeded_config("learned", cfg, 1)
    cfg = estimator_config("learned", {"start": {"_target_": "twoview.models.EightPointStart"}})
    with pytest.raises(UsageError, match="EightPointStart has no sampler seed"):
        mod.seeded_config("learned", cfg, 1)
    cfg = estimator_config("learned", {"start": {"_target_": "twoview.models.PoseLibStart",
                                                 "threshold_px": 3.0}})
    start = mod.seeded_config("learned", cfg, 4).start
    assert start.seed == 4 and start.threshold_px == 3.0  # the row's own settings are kept
    assert mod.seeded_config("poselib", estimator_config("poselib"), 5).seed == 5
    with pytest.raises(SystemExit):
        mod.main(["--estimators", "poselib", "--seeds", "0"])
    with pytest.raises(SystemExit):
        mod.main(["--estimators", "learned"])  # no --ckpt
