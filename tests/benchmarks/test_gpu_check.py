"""scripts/gpu_check.sh --dry-run: the GPU check's steps on the CPU at --quick sizes, so the
script cannot rot on machines without a GPU; its one JSON holds every figure."""

from __future__ import annotations

import json
import os
import shutil
import subprocess
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]

pytestmark = pytest.mark.slow


@pytest.mark.skipif(shutil.which("bash") is None, reason="bash not found")
def test_gpu_check_dry_run(tmp_path):
    out = tmp_path / "gpu_check.json"
    proc = subprocess.run(
        ["bash", "scripts/gpu_check.sh", "--dry-run", str(out)], cwd=ROOT,
        capture_output=True, text=True, timeout=900, env={**os.environ, "OMP_NUM_THREADS": "1"},
    )
    assert proc.returncode == 0, proc.stdout[-2000:] + proc.stderr[-2000:]
    report = json.loads(out.read_text())
    assert report["dry_run"] is True and report["device"] == "cpu"
    assert set(report["ihls"]) == {"64", "256", "1024"}
    for row in report["ihls"].values():
        assert row["magsac_cpu_pairs_per_s"] > 0
        assert all(v > 0 for v in row["speedup_vs_magsac_cpu"].values())
        assert row["machine_limit"]["f64_over_f32"] > 0
    assert isinstance(report["goal_ihls_10x_magsac_cpu_at_1024"]["met"], bool)
    assert len(report["train_step"]) == 3
    train = report["train_one_epoch"]
    assert train["wall_s"] > 0 and "val/auc@5" in train["last_logged"]
