"""Smoke test: benchmarks/ihls.py --quick runs, prints its tables and writes its JSON."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]


def test_ihls_benchmark_quick(tmp_path):
    out = tmp_path / "ihls.json"
    proc = subprocess.run(
        [sys.executable, "benchmarks/ihls.py", "--quick", "--out", str(out)],
        cwd=ROOT, capture_output=True, text=True, timeout=300,
        env={**os.environ, "OMP_NUM_THREADS": "1"},
    )
    assert proc.returncode == 0, proc.stderr[-2000:]
    for title in ("## Implicit vs unrolled", "## Throughput", "## Machine limit", "## Goals"):
        assert title in proc.stdout
    report = json.loads(out.read_text())
    methods = {row["method"] for row in report["throughput"]}
    assert {"IHLS dense Gram (LSQ start)", "IHLS structured Gram (LSQ start)"} <= methods
    assert all(row["pairs_per_s"] > 0 for row in report["throughput"])
