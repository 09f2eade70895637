"""Tests for scripts/fetch_data.py, run as a subprocess with no network access."""

from __future__ import annotations

import os
import pickle
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

REPO = Path(__file__).resolve().parents[2]
SCRIPT = REPO / "scripts" / "fetch_data.py"
SHARED_INDEX = REPO.parent / "shared" / "data" / "loftr_index"

MD = "megadepth_test_1500_scene_info"
SN = "scannet_test_1500"
MD_SCENES = ["0015_0.1_0.3", "0015_0.3_0.5", "0022_0.1_0.3", "0022_0.3_0.5", "0022_0.5_0.7"]
EXPECTED = [f"{MD}/megadepth_test_1500.txt"] + [f"{MD}/{s}.npz" for s in MD_SCENES]
EXPECTED += [f"{SN}/{n}" for n in ("test.npz", "intrinsics.npz", "scannet_test.txt")]
EXPECTED += [f"{SN}/statistics.json"]

needs_shared = pytest.mark.skipif(
    not SHARED_INDEX.is_dir(), reason=f"shared LoFTR index folder not found at {SHARED_INDEX}"
)


def run(*args: str | Path) -> subprocess.CompletedProcess:
    # An unroutable proxy makes any accidental download fail fast instead of hanging.
    env = {**os.environ, "https_proxy": "http://127.0.0.1:9", "http_proxy": "http://127.0.0.1:9"}
    return subprocess.run(
        [sys.executable, str(SCRIPT), *map(str, args)],
        capture_output=True,
        text=True,
        timeout=120,
        env=env,
    )


def test_dry_run_lists_files_without_network(tmp_path):
    res = run("--dry-run", "--dest", tmp_path)
    assert res.returncode == 0, res.stderr
    for rel in EXPECTED:
        assert f"raw.githubusercontent.com/zju3dv/LoFTR/master/assets/{rel}" in res.stdout
        assert str(tmp_path / rel) in res.stdout
    assert list(tmp_path.iterdir()) == []  # nothing written


def test_dry_run_one_benchmark(tmp_path):
    res = run("--dry-run", "--benchmark", "scannet", "--dest", tmp_path)
    assert res.returncode == 0, res.stderr
    assert "test.npz" in res.stdout and MD not in res.stdout


@needs_shared
def test_from_dir_copies_and_files_load(tmp_path):
    res = run("--from-dir", SHARED_INDEX, "--dest", tmp_path)
    assert res.returncode == 0, res.stderr
    for rel in EXPECTED:
        assert (tmp_path / rel).is_file(), rel
    assert not list(tmp_path.rglob("*.part"))

    listed = (tmp_path / MD / "megadepth_test_1500.txt").read_text().split()
    assert sorted(listed) == MD_SCENES
    for scene in MD_SCENES:
        info = np.load(tmp_path / MD / f"{scene}.npz", allow_pickle=True)
        assert {"image_paths", "depth_paths", "intrinsics", "poses", "pair_infos"} <= set(info)
        assert len(info["image_paths"]) == len(info["poses"]) > 0

    with np.load(tmp_path / SN / "test.npz") as test:
        assert test["name"].ndim == 2 and test["name"].shape[1] == 4
        assert test["rel_pose"].shape == (test["name"].shape[0], 12)
    with np.load(tmp_path / SN / "intrinsics.npz") as K:
        assert all(K[k].shape == (3, 3) for k in K.files)

    # Idempotent: a second run keeps the valid files.
    again = run("--from-dir", SHARED_INDEX, "--dest", tmp_path)
    assert again.returncode == 0, again.stderr


def test_network_failure_message(tmp_path):
    res = run("--dest", tmp_path, "--benchmark", "scannet", "--timeout", "5")
    assert res.returncode == 1
    assert "could not download" in res.stderr and "--from-dir" in res.stderr
    assert not list(tmp_path.rglob("*.npz"))


def test_missing_source_file(tmp_path):
    res = run("--from-dir", tmp_path / "empty", "--dest", tmp_path / "out")
    assert res.returncode == 1
    assert "not found" in res.stderr


@needs_shared
def test_checksum_mismatch_rejected(tmp_path):
    src = tmp_path / "src"
    shutil.copytree(SHARED_INDEX / SN, src / SN)
    (src / SN / "scannet_test.txt").write_text("other.npz\n")
    res = run("--from-dir", src, "--dest", tmp_path / "out", "--benchmark", "scannet")
    assert res.returncode == 1
    assert "checksum mismatch" in res.stderr
    assert not (tmp_path / "out" / SN / "scannet_test.txt").exists()


class _Evil:
    def __reduce__(self):
        return (os.system, ("echo pwned",))


@needs_shared
def test_unsafe_pickle_rejected_even_without_checksum(tmp_path):
    src = tmp_path / "src"
    shutil.copytree(SHARED_INDEX / MD, src / MD)
    (src / MD / "0015_0.1_0.3.npz").write_bytes(pickle.dumps({"image_paths": _Evil()}))
    res = run(
        "--from-dir", src, "--dest", tmp_path / "out", "--benchmark", "megadepth", "--no-checksum"
    )
    assert res.returncode == 1
    assert "refusing to unpickle" in res.stderr
    assert "pwned" not in res.stdout
    assert not (tmp_path / "out" / MD / "0015_0.1_0.3.npz").exists()
