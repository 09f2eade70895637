"""Smoke tests: every script in benchmarks/ runs with --quick, prints its tables and writes
its JSON, so none of them can rot unnoticed."""

from __future__ import annotations

import json
import os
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
    assert SCRIPTS == ["estimators.py", "ihls.py", "train_step.py"], \
        f"add a --quick test for {SCRIPTS}"


def test_estimators_benchmark_quick(tmp_path):
    out = tmp_path / "estimators.json"
    proc = _quick("estimators.py", out)
    assert proc.returncode == 0, proc.stderr[-2000:]
    assert "## Estimators on the first 8 pairs of synthetic_hard" in proc.stdout
    report = json.loads(out.read_text())
    names = [row["estimator"] for row in report["rows"]]
    record = json.loads((ROOT / "conf" / "protocol" / "learned_fast.json").read_text())
    fast = {**record["chosen"], **record["fixed"]}
    assert len(report["variants"]) == 1
    fast_row = f"learned {report['variants'][0]} (batched)"
    assert names == ["learned (batched)", "learned (1 at a time)", fast_row, "magsac_px",
                     "poselib", "ransac"]
    # every row is built from its config, as eval.py builds it (PoseLib at its 2 px)
    settings = {row["estimator"]: row.get("settings", {}) for row in report["rows"]}
    assert settings["poselib"]["threshold_px"] == 2.0
    assert settings["learned (batched)"]["start"] == "poselib"
    assert {k: settings[fast_row][k] for k in fast} == fast
    assert all(row["n_pairs"] == 8 and row["ms_per_pair"] > 0 for row in report["rows"])
    assert set(report["ratios"]) == {f"{row} / {ref}" for ref in ("magsac_px", "poselib")
                                     for row in ("learned (batched)", fast_row)}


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
    assert len(rows) == 3
    assert all(row["step_ms"] > 0 for row in rows)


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
