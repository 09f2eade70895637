"""eval.py on the shared 7-pair ScanNet-1500 sample with SIFT matches, in subprocesses."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]
SAMPLE = ROOT.parent / "shared/data/scannet1500_sample"
SCHEMA = {"benchmark", "estimator", "settings", "n_pairs", "auc@5", "auc@10", "auc@20",
          "median_error", "failures", "per_pair"}


def _eval(*args: str) -> subprocess.CompletedProcess:
    env = dict(os.environ, WANDB_MODE="offline", HYDRA_FULL_ERROR="0", OMP_NUM_THREADS="1")
    return subprocess.run([sys.executable, "eval.py", *args], cwd=ROOT, env=env, text=True,
                          capture_output=True, timeout=240)


@pytest.mark.skipif(not SAMPLE.is_dir(), reason=f"shared ScanNet-1500 sample absent: {SAMPLE}")
@pytest.mark.parametrize("estimator", ["magsac", "ransac"])
def test_eval_scannet_sample(tmp_path: Path, estimator: str) -> None:
    root = os.path.relpath(SAMPLE, ROOT)  # the documented ../shared/data/... form
    proc = _eval("benchmark=scannet1500", f"data.root={root}", "matcher=sift",
                 f"estimator={estimator}", "progress=false", f"hydra.run.dir={tmp_path}")
    assert proc.returncode == 0, proc.stderr[-3000:]
    assert "AUC@5" in proc.stdout and estimator in proc.stdout
    result = json.loads((tmp_path / "results.json").read_text())
    assert set(result) == SCHEMA
    assert result["benchmark"] == "scannet1500" and result["estimator"] == estimator
    assert result["n_pairs"] == 7 and len(result["per_pair"]) == 7
    ids = [p["id"] for p in result["per_pair"]]
    assert ids[0] == "scene0711_00_1680_1995" and len(set(ids)) == 7
    assert all(i.startswith("scene07") and i.count("_") == 3 for i in ids)
    assert set(result["per_pair"][0]) == {"id", "err_R", "err_t", "time_s"}
    assert 0.0 <= result["auc@5"] <= result["auc@10"] <= result["auc@20"] <= 1.0


def test_eval_image_benchmark_without_root_names_the_readme(tmp_path: Path) -> None:
    proc = _eval("benchmark=scannet1500", "progress=false", f"hydra.run.dir={tmp_path}")
    assert proc.returncode != 0
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and "data/README.md" in lines[0] and "data.root" in lines[0]
    assert "data.root" in proc.stderr


@pytest.mark.skipif(not SAMPLE.is_dir(), reason=f"shared ScanNet-1500 sample absent: {SAMPLE}")
def test_compare_on_scannet_sample(tmp_path: Path) -> None:
    """compare mode resolves data.root and the matcher inside image benchmarks; poselib runs
    there, and the matcher runs once per pair (one disk-cache file each)."""
    root = os.path.relpath(SAMPLE, ROOT)
    names = ("ransac", "magsac_px", "poselib", "ihls")
    proc = _eval("benchmark=scannet1500", f"compare=[{','.join(names)}]",
                 "compare_benchmarks=[scannet1500]", f"data.root={root}", "matcher=sift",
                 f"data.match_cache={tmp_path / 'matches'}", "progress=false",
                 f"hydra.run.dir={tmp_path}")
    assert proc.returncode == 0, proc.stderr[-3000:]
    for name in names:
        result = json.loads((tmp_path / "compare" / "scannet1500" / f"{name}.json").read_text())
        assert result["n_pairs"] == 7 and result["per_pair"][0]["id"] == "scene0711_00_1680_1995"
        assert name in proc.stdout
    (key,) = (tmp_path / "matches").iterdir()
    assert len(list(key.glob("*.pt"))) == 7
