"""scripts/sweep_threshold.py: validation stream only, benchmark settings, the estimator's
config, the bootstrap, table and JSON."""

from __future__ import annotations

import importlib.util
import json
from pathlib import Path

import numpy as np
import pytest

from twoview.data import SPLITS

REPO = Path(__file__).resolve().parents[2]
SCRIPT = REPO / "scripts" / "sweep_threshold.py"


def _module():
    spec = importlib.util.spec_from_file_location("sweep_threshold", SCRIPT)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod




def test_preset_takes_the_benchmark_settings_but_not_its_pairs() -> None:
    mod = _module()
    over = mod.preset_overrides("synthetic_hard")
    hard = SPLITS["synthetic_hard"]
    assert over == {"outlier_ratio": hard.outlier_ratio, "outlier_weights": hard.outlier_weights}
    pairs = mod.validation_pairs("val", "synthetic_hard", 3, 0)
    assert [p["pair_id"] for p in pairs] == [f"synthetic_val/{i:06d}" for i in range(3)]
    assert all(0.5 <= p["outlier_ratio"] <= 0.8 for p in pairs)


@pytest.mark.parametrize("split", ["synthetic_hard", "easy", "extreme"])
def test_test_splits_are_refused(split: str, capsys: pytest.CaptureFixture) -> None:
    with pytest.raises(SystemExit) as exc:
        _module().main(["--estimator", "magsac_px", "--values", "1", "--split", split])
    assert exc.value.code == 2 and "test) split" in capsys.readouterr().err


def test_choose_prefers_auc5_then_auc10_then_the_smaller_value() -> None:
    choose = _module().choose
    rows = [{"value": 1.0, "auc@5": 50.0, "auc@10": 60.0},
            {"value": 2.0, "auc@5": 55.0, "auc@10": 58.0},
            {"value": 3.0, "auc@5": 55.0, "auc@10": 58.0}]
    assert choose(rows) == 2.0
    rows[0]["auc@5"] = 55.0
    assert choose(rows) == 1.0


def test_sweep_prints_a_table_and_writes_json(tmp_path: Path,
                                             capsys: pytest.CaptureFixture) -> None:
    out = tmp_path / "sweep.json"
    assert _module().main(["--estimator", "magsac_px", "--values", "0.5,2", "--num-pairs", "4",
                           "--out", str(out)]) == 0
    stdout = capsys.readouterr().out
    assert "threshold_px=0.5" in stdout and "threshold_px=2" in stdout
    record = json.loads(out.read_text())
    assert record["split"] == "val" and record["preset"] == "synthetic_hard"
    assert record["num_pairs"] == 4 and [r["value"] for r in record["rows"]] == [0.5, 2.0]
    assert record["chosen"] in (0.5, 2.0) and f"= {record['chosen']:g}" in stdout
    assert record["command"].startswith("python scripts/sweep_threshold.py --estimator")
    assert all(0 <= r["auc@5"] <= r["auc@10"] <= r["auc@20"] <= 100 for r in record["rows"])
    assert all(r["auc@5_std"] >= 0 for r in record["rows"])
    assert sum(r["win_rate"] for r in record["rows"]) == pytest.approx(1.0)
    assert "bootstrap over pairs" in stdout and record["rule"] == _module().RULE


def test_the_estimator_is_built_from_its_config_with_one_override() -> None:
    mod = _module()
    est = mod.build_from_config("poselib", {"threshold_px": 0.75})
    assert est.threshold_px == 0.75 and est.seed == 0 and est.min_iterations == 1000
    ihls = mod.build_from_config("ihls", {"magsac_threshold_px": 3.0})
    assert ihls.magsac_threshold_px == 3.0 and ihls.init == "magsac"
    with pytest.raises(ValueError, match="no parameter 'threshold'"):
        mod.build_from_config("magsac_px", {"threshold": 1.0})


def test_bootstrap_std_and_win_rate() -> None:
    mod = _module()
    rng = np.random.default_rng(1)
    good = rng.uniform(0, 3, 100)
    errors = np.stack([good, good + 4.0, np.full(100, np.inf)])  # second always worse
    std, win = mod.bootstrap([1.0, 2.0, 3.0], errors, resamples=200)
    assert win.tolist() == [1.0, 0.0, 0.0]
    assert std[0] > 0 and std[2] == 0  # all failures: AUC 0 in every resample
    tied = np.stack([good, good])  # equal AUCs: the rule takes the smaller value
    assert mod.bootstrap([2.0, 1.0], tied, resamples=50)[1].tolist() == [0.0, 1.0]
    with pytest.raises(ValueError, match="errors must be"):
        mod.bootstrap([1.0], errors)


def test_grid_settings_and_the_fastest_choice_at_the_reference_accuracy() -> None:
    mod = _module()
    assert mod.parse_settings("a=1,2; b=0.5; c=poselib", ";") == {"a": [1, 2], "b": [0.5],
                                                                   "c": ["poselib"]}
    with pytest.raises(ValueError):
        mod.parse_settings("a", ";")
    rows = [{"settings": {"h": 4096}, "auc@5": 80.0, "ms_per_pair": 200.0},
            {"settings": {"h": 512}, "auc@5": 80.5, "ms_per_pair": 30.0},
            {"settings": {"h": 128}, "auc@5": 79.0, "ms_per_pair": 10.0}]
    assert mod.choose_fastest(rows, {"h": 4096})["settings"] == {"h": 512}
    assert mod.choose_fastest(rows)["settings"] == {"h": 512}  # the best row
    assert mod.choose_fastest(rows, tolerance=2.0)["settings"] == {"h": 128}
    with pytest.raises(ValueError, match="reference"):
        mod.choose_fastest(rows, {"h": 7})


def test_several_checkpoints_score_each_combination_by_its_mean() -> None:
    mod = _module()

    def rows(a5: float, b5: float) -> list[dict]:
        return [{"settings": {"s": s}, "auc@5": v, "auc@10": v + 1, "auc@20": v + 2,
                 "median_error": 0.3, "failures": f, "ms_per_pair": 10.0 * (i + 1)}
                for i, (s, v, f) in enumerate((("a", a5, 0), ("b", b5, 2)))]

    merged = mod.mean_over_checkpoints([rows(80.0, 79.0), rows(84.0, 86.0)])
    assert [r["settings"] for r in merged] == [{"s": "a"}, {"s": "b"}]
    assert merged[0]["auc@5"] == pytest.approx(82.0) and merged[1]["auc@5"] == pytest.approx(82.5)
    assert merged[1]["auc@5_by_checkpoint"] == [79.0, 86.0] and merged[1]["failures"] == 2
    # the first checkpoint alone would pick "a"; the mean picks "b"
    assert mod.choose_fastest(merged)["settings"] == {"s": "b"}
    assert mod.mean_over_checkpoints([rows(1.0, 2.0)]) == rows(1.0, 2.0)
    with pytest.raises(ValueError):  # checkpoints swept over different combinations
        mod.mean_over_checkpoints([rows(1.0, 2.0), rows(1.0, 2.0)[:1]])


def test_several_checkpoints_need_a_grid(capsys: pytest.CaptureFixture) -> None:
    with pytest.raises(SystemExit):
        _module().main(["--estimator", "poselib", "--values", "1,2", "--num-pairs", "2",
                        "--ckpt", "a.ckpt", "--ckpt", "b.ckpt"])
    assert "several --ckpt need --grid" in capsys.readouterr().err


def test_a_numeric_reference_is_an_auc_from_outside_the_grid() -> None:
    mod = _module()
    assert mod.parse_reference("86.5") == 86.5
    assert mod.parse_reference("h=512,k=poselib") == {"h": 512, "k": "poselib"}
    assert mod.parse_reference(None) is None
    rows = [{"settings": {"h": 4096}, "auc@5": 80.0, "ms_per_pair": 200.0},
            {"settings": {"h": 512}, "auc@5": 79.7, "ms_per_pair": 30.0},
            {"settings": {"h": 128}, "auc@5": 79.0, "ms_per_pair": 10.0}]
    assert mod.choose_fastest(rows, 80.0, 0.3)["settings"] == {"h": 512}
    assert mod.choose_fastest(rows, 81.0, 1.0)["settings"] == {"h": 4096}
    assert mod.choose_fastest(rows, 81.0, 2.0)["settings"] == {"h": 128}
    with pytest.raises(ValueError, match="no combination reaches AUC@5 80.70"):
        mod.choose_fastest(rows, 81.0, 0.3)
