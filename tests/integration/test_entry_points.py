"""train.py and eval.py end to end, in subprocesses (as a user runs them)."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest
import torch
import yaml

ROOT = Path(__file__).resolve().parents[2]
SCHEMA = {"benchmark", "estimator", "settings", "n_pairs", "auc@5", "auc@10", "auc@20",
          "median_error", "failures", "per_pair"}
TINY_DATA = [
    "data.train.num_pairs=8", "data.val.num_pairs=4", "data.batch_size=4",
    "data.train.num_matches=[64,96]", "data.train.max_matches=96",
    "data.val.num_matches=[64,96]", "data.val.max_matches=96",
]


def _run(script: str, *args: str, timeout: int = 240) -> subprocess.CompletedProcess:
    env = dict(os.environ, WANDB_MODE="offline", HYDRA_FULL_ERROR="0")
    return subprocess.run([sys.executable, script, *args], cwd=ROOT, env=env, text=True,
                          capture_output=True, timeout=timeout)


def test_train_fast_dev_run(tmp_path: Path) -> None:
    proc = _run("train.py", "debug=fast", *TINY_DATA, f"hydra.run.dir={tmp_path}")
    assert proc.returncode == 0, proc.stderr[-3000:]
    assert (tmp_path / "config_resolved.yaml").exists()


@pytest.mark.slow  # a subprocess or training run of more than 10 s
def test_train_short_fit_saves_checkpoint_and_table(tmp_path: Path) -> None:
    proc = _run("train.py", *TINY_DATA, "trainer.max_epochs=1", "final_eval.max_pairs=2",
                "final_eval.benchmarks=[synthetic_easy]", "final_eval.estimators=[lsq,learned]",
                f"hydra.run.dir={tmp_path}")
    assert proc.returncode == 0, proc.stderr[-3000:]
    assert (tmp_path / "checkpoints" / "last.ckpt").exists()
    assert (tmp_path / "checkpoints" / "best.ckpt").exists()
    table = (tmp_path / "final_eval" / "table.md").read_text()
    assert "learned" in table and "lsq" in table
    result = json.loads((tmp_path / "final_eval" / "synthetic_easy" / "learned.json").read_text())
    assert set(result) == SCHEMA and result["n_pairs"] == 2
    # the checkpoint drives eval.py's learned estimator
    ckpt = tmp_path / "checkpoints" / "last.ckpt"
    eval_dir = tmp_path / "eval"
    proc = _run("eval.py", "benchmark=synthetic_hard", "estimator=learned", f"ckpt={ckpt}",
                "benchmark.max_pairs=3", "progress=false", f"hydra.run.dir={eval_dir}")
    assert proc.returncode == 0, proc.stderr[-3000:]
    result = json.loads((eval_dir / "results.json").read_text())
    assert set(result) == SCHEMA and result["estimator"] == "learned" and result["n_pairs"] == 3


@pytest.mark.parametrize("estimator", ["ransac", "magsac", "magsac_px", "lsq", "ihls"])
def test_eval_writes_results_json(tmp_path: Path, estimator: str) -> None:
    proc = _run("eval.py", "benchmark=synthetic_easy", f"estimator={estimator}",
                "benchmark.max_pairs=3", "progress=false", f"hydra.run.dir={tmp_path}")
    assert proc.returncode == 0, proc.stderr[-3000:]
    result = json.loads((tmp_path / "results.json").read_text())
    assert set(result) == SCHEMA
    assert result["estimator"] == estimator and result["n_pairs"] == 3
    assert len(result["per_pair"]) == 3
    assert set(result["per_pair"][0]) == {"id", "err_R", "err_t", "time_s"}
    # the estimator's threshold as its config sets it, in the JSON and in the printed table
    cfg = yaml.safe_load((ROOT / "conf" / "estimator" / f"{estimator}.yaml").read_text())
    param = {"lsq": None, "ihls": "magsac_threshold_px"}.get(estimator, "threshold_px")
    if param is None:
        assert result["settings"] == {}
    else:
        value = cfg.get(param, 5.0)  # magsac: its constructor's 5 px
        assert result["settings"][param] == value
        assert f"{param}={value:g}" in proc.stdout
    record = json.loads((tmp_path / "run_record.json").read_text())
    assert record["torch_threads"] == 2  # conf/eval.yaml's num_threads, not the shell's
    assert 0.0 <= result["auc@5"] <= result["auc@10"] <= result["auc@20"] <= 1.0
    assert estimator in proc.stdout


def test_eval_unknown_estimator_is_one_clear_line() -> None:
    proc = _run("eval.py", "estimator=nope")
    assert proc.returncode != 0
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and "unknown estimator 'nope'" in lines[0] and "magsac" in lines[0]


def test_eval_missing_checkpoint_is_one_clear_line(tmp_path: Path) -> None:
    missing = tmp_path / "missing.ckpt"
    proc = _run("eval.py", "estimator=learned", f"ckpt={missing}", f"hydra.run.dir={tmp_path}")
    assert proc.returncode != 0
    assert str(missing) in proc.stderr.strip().splitlines()[-1]


def test_eval_compare_runs_estimators_on_the_same_pairs(tmp_path: Path) -> None:
    proc = _run("eval.py", "compare=[lsq,ihls,learned]", "compare_benchmarks=[synthetic_hard]",
                "benchmark.max_pairs=2", "progress=false", f"hydra.run.dir={tmp_path}")
    assert proc.returncode == 0, proc.stderr[-3000:]
    out = tmp_path / "compare" / "synthetic_hard"
    ids = [[p["id"] for p in json.loads((out / f"{e}.json").read_text())["per_pair"]]
           for e in ("lsq", "ihls")]
    assert ids[0] == ids[1] and len(ids[0]) == 2
    assert not (out / "learned.json").exists()  # no checkpoint given: skipped, not an error
    assert "ihls" in (tmp_path / "compare" / "table.md").read_text()


def _step(run_dir: Path, name: str = "last") -> int:
    ckpt = torch.load(run_dir / "checkpoints" / f"{name}.ckpt", map_location="cpu",
                      weights_only=True)
    return int(ckpt["global_step"])


@pytest.mark.slow  # a subprocess or training run of more than 10 s
def test_resume_from_last_continues_the_step_count(tmp_path: Path) -> None:
    # The monitor "epoch" in mode min improves only at epoch 0: last.ckpt must still follow
    # every later epoch (Lightning's own save_last would stay at the best one).
    common = [*TINY_DATA, "final_eval.enabled=false", f"hydra.run.dir={tmp_path}",
              "optimized_metric=epoch", "callbacks.model_checkpoint.mode=min"]
    proc = _run("train.py", "trainer.max_epochs=2", *common)
    assert proc.returncode == 0, proc.stderr[-3000:]
    per_epoch = 2  # 8 pairs / batch 4
    assert _step(tmp_path) == 2 * per_epoch
    assert _step(tmp_path, "best") == per_epoch
    record = json.loads((tmp_path / "run_record.json").read_text())
    assert record["seed"] == 0 and len(record["data_hash"]) == 16 and "git_commit" in record
    proc = _run("train.py", "trainer.max_epochs=3", "ckpt_path=last", *common)
    assert proc.returncode == 0, proc.stderr[-3000:]
    assert _step(tmp_path) == 3 * per_epoch
    assert sorted(p.name for p in (tmp_path / "checkpoints").iterdir()) == ["best.ckpt",
                                                                          "last.ckpt"]


@pytest.mark.slow  # a subprocess or training run of more than 10 s
def test_ddp_sim_fit_counts_each_val_pair_once(tmp_path: Path) -> None:
    """2 gloo processes; DistributedSampler pads 5 val pairs to 6, PoseAUC dedups to 5."""
    data = [a.replace("data.val.num_pairs=4", "data.val.num_pairs=5")
            .replace("data.batch_size=4", "data.batch_size=2") for a in TINY_DATA]
    proc = _run("train.py", "trainer=ddp_sim", *data, "trainer.max_epochs=1",
                "final_eval.enabled=false", f"hydra.run.dir={tmp_path}")
    assert proc.returncode == 0, proc.stderr[-3000:]
    import csv

    rows = list(csv.DictReader((tmp_path / "csv" / "version_0" / "metrics.csv").open()))
    counts = [float(r["val/n_pairs"]) for r in rows if r.get("val/n_pairs")]
    assert counts == [5.0]


def test_compare_rows_of_one_config_with_their_own_overrides(tmp_path: Path) -> None:
    """``NAME@LABEL`` rows: the same config with other settings, on the same pairs."""
    from twoview.errors import UsageError
    from twoview.runner import compare

    results = compare(["synthetic_hard"], ["ihls", "ihls@wide"],
                      {"ihls@wide": {"magsac_threshold_px": 3.0}}, 2, tmp_path)
    assert [r.estimator for r in results] == ["ihls", "ihls@wide"]
    assert results[1].settings["magsac_threshold_px"] == 3.0
    assert results[0].settings["magsac_threshold_px"] != 3.0
    assert [p["id"] for p in results[0].per_pair] == [p["id"] for p in results[1].per_pair]
    assert (tmp_path / "synthetic_hard" / "ihls@wide.json").exists()
    with pytest.raises(UsageError, match="no key 'threshold'"):
        compare(["synthetic_hard"], ["ihls@x"], {"ihls@x": {"threshold": 1.0}}, 2, tmp_path)
