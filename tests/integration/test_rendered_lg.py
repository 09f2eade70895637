"""The LightGlue match-cache experiments end to end: builder script, train.py, eval.py."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest
import torch

from twoview.data import MatchCacheDataset
from twoview.lit import GeometryHeadModule, MatchCacheDataModule

ROOT = Path(__file__).resolve().parents[2]


def _run(script: str, *args: str, timeout: int = 600) -> subprocess.CompletedProcess:
    env = dict(os.environ, WANDB_MODE="offline", HYDRA_FULL_ERROR="0", OMP_NUM_THREADS="1")
    return subprocess.run([sys.executable, script, *args], cwd=ROOT, env=env, text=True,
                          capture_output=True, timeout=timeout)


def test_datamodule_feeds_the_geometry_head(stub_match_cache: Path) -> None:
    dm = MatchCacheDataModule(str(stub_match_cache), {"split": "train"},
                              {"split": "val", "num_pairs": 1}, max_matches=32, batch_size=2)
    dm.setup("fit")
    assert len(dm.datasets["train"]) == 4 and len(dm.datasets["val"]) == 1
    batch = next(iter(dm.train_dataloader()))
    assert batch["x0"].shape == (2, 32, 2) and batch["x0_gt"].shape == (2, 64, 2)
    from hydra import compose, initialize_config_dir
    from hydra.core.global_hydra import GlobalHydra

    GlobalHydra.instance().clear()
    with initialize_config_dir(config_dir=str(ROOT / "conf"), version_base="1.3"):
        cfg = compose("train", ["experiment=rendered_lg_ihls",
                                f"data.match_cache_dir={stub_match_cache}"])
    module = GeometryHeadModule(cfg.module.model, cfg.module.loss)
    assert module.head.tau_schema == dm.datasets["train"].tau_schema
    out = module(batch)
    loss, _ = module.loss(out["F"], batch, valid=out["converged"], weights=out["weights"])
    assert torch.isfinite(loss)
    with pytest.raises(FileNotFoundError, match="build_match_cache.py"):
        MatchCacheDataModule(str(stub_match_cache / "nope"), {"split": "train"},
                             {"split": "val"}).setup("fit")


@pytest.mark.slow  # an eval.py subprocess (about 10-20 s under load)
def test_missing_cache_is_one_clear_line(tmp_path: Path) -> None:
    proc = _run("eval.py", "benchmark=rendered_lg", "estimator=poselib",
                f"data.match_cache_dir={tmp_path}", f"hydra.run.dir={tmp_path}/run",
                timeout=120)
    assert proc.returncode != 0 and "Traceback" not in proc.stderr
    assert "build_match_cache.py" in proc.stderr and str(tmp_path / "test") in proc.stderr


@pytest.mark.slow  # a training subprocess of more than 10 s
def test_train_rendered_lg_ihls_on_a_tiny_cache(stub_match_cache: Path, tmp_path: Path) -> None:
    out = tmp_path / "run"
    proc = _run("train.py", "experiment=rendered_lg_ihls",
                f"data.match_cache_dir={stub_match_cache}", "+trainer.max_steps=2",
                "trainer.max_epochs=1", "data.batch_size=2",
                "data.val.num_pairs=null",  # the stub cache's val split holds 2 pairs
                f"hydra.run.dir={out}")
    assert proc.returncode == 0, proc.stderr[-4000:]
    table = (out / "final_eval" / "table.md").read_text()
    for est in ("ransac", "magsac_px", "poselib", "ihls", "learned"):
        assert f" {est} " in table
    assert (out / "checkpoints" / "last.ckpt").exists()
    ckpt = torch.load(out / "checkpoints" / "last.ckpt", map_location="cpu", weights_only=True)
    assert tuple(ckpt["hyper_parameters"]["model"]["tau_schema"]) == \
        MatchCacheDataset(stub_match_cache / "train").tau_schema


@pytest.mark.slow  # the pretrained LightGlue matcher in a subprocess
def test_builder_script_with_lightglue(tmp_path: Path) -> None:
    pytest.importorskip("kornia")
    args = ["matcher=aliked_lightglue", "matcher.max_keypoints=256", "data=rendered_photo",
            "split=test", "num_pairs=2", "shard_size=1", "num_gt=64",
            "data.test.image_size=[120,160]", f"out_dir={tmp_path}/test",
            f"hydra.run.dir={tmp_path}/hydra", "progress=false"]
    proc = _run("scripts/build_match_cache.py", *args)
    if proc.returncode != 0 and "weights" in proc.stderr.lower():
        pytest.skip(f"LightGlue weights not installed: {proc.stderr.strip()[-200:]}")
    assert proc.returncode == 0, proc.stderr[-4000:]
    manifest = json.loads((tmp_path / "test" / "manifest.json").read_text())
    assert manifest["tau_schema"][0] == "aliked_lightglue.confidence"
    assert manifest["config"]["matcher"]["max_keypoints"] == 256
    assert manifest["config"]["dataset"]["textures"][0] == "chelsea"
    ds = MatchCacheDataset(tmp_path / "test", max_matches=256)
    item = ds[1]
    assert item["image_size"].tolist() == [120, 160] and int(item["mask"].sum()) > 8
    # rerun: finished shards are kept; another matcher setting is refused in one line
    again = _run("scripts/build_match_cache.py", *args)
    assert again.returncode == 0 and "2 pairs in 2 shards" in again.stdout
    other = _run("scripts/build_match_cache.py", *args[:1], "matcher.max_keypoints=128",
                 *args[2:])
    assert other.returncode != 0 and "Traceback" not in other.stderr
    assert "differs in matcher.max_keypoints" in other.stderr
