"""estimators.pretrained: the shipped heads (ckpt=pretrained:<name>), pinned by sha256, with
their metadata; refused when the name is unknown or the file is not the pinned one."""

from __future__ import annotations

import dataclasses
import json
import subprocess
import sys
from pathlib import Path

import pytest
import torch

from twoview.data.match_cache_build import file_sha256
from twoview.errors import UsageError
from twoview.estimators import build
from twoview.estimators.checkpoints import read_checkpoint
from twoview.estimators.pretrained import (
    METADATA_KEY,
    PRETRAINED,
    pretrained_for_matcher,
    resolve_checkpoint,
)
from twoview.lit import GeometryHeadModule
from twoview.models import GeometryHead
from twoview.models.matchers.lightglue import tau_schema as lightglue_tau_schema
from twoview.models.matchers.sift import SIFTMatcher
from twoview.models.tau_schema import check_tau_schema

ROOT = Path(__file__).resolve().parents[2]


@pytest.mark.parametrize("name", sorted(PRETRAINED))
def test_every_shipped_head_loads_with_its_matchers_schema_and_metadata(name: str) -> None:
    path = resolve_checkpoint(f"pretrained:{name}")
    assert path.is_file() and path.stat().st_size < 2e6
    est = build("learned", ckpt=f"pretrained:{name}")
    assert isinstance(est.head, GeometryHead)
    entry = PRETRAINED[name]
    own, foreign = ((SIFTMatcher.tau_schema, lightglue_tau_schema("aliked"))
                    if entry.matcher == "sift" else
                    (lightglue_tau_schema(entry.matcher.split("_")[0]), SIFTMatcher.tau_schema))
    assert est.head.tau_schema == own
    meta = read_checkpoint(path)[METADATA_KEY]
    assert meta["name"] == name and meta["matcher"] == entry.matcher
    assert meta["command"].startswith("python train.py")
    assert len(meta["commit"]) == 40 and isinstance(meta["seed"], int)
    assert meta["monitor"] == "val/auc@5" and 0.0 < meta["validation_score"] <= 1.0
    # a head refuses the tau of another matcher by its schema
    with pytest.raises(ValueError, match="schema"):
        check_tau_schema(est.head.tau_schema, foreign)


def test_pretrained_for_matcher() -> None:
    assert pretrained_for_matcher("aliked_lightglue") == "pretrained:aliked_lightglue"
    assert pretrained_for_matcher("sift") == "pretrained:sift"
    assert pretrained_for_matcher("disk_lightglue") == "pretrained:disk_lightglue"
    assert pretrained_for_matcher("no_such_matcher") is None


def test_unknown_name_lists_the_shipped_heads() -> None:
    with pytest.raises(UsageError, match="no shipped head of that name; shipped: "
                                         "pretrained:aliked_lightglue"):
        build("learned", ckpt="pretrained:loftr")


def test_a_file_that_is_not_the_pinned_one_is_refused(monkeypatch, tmp_path: Path) -> None:
    entry = PRETRAINED["aliked_lightglue"]
    monkeypatch.setitem(PRETRAINED, "aliked_lightglue",
                        dataclasses.replace(entry, sha256="0" * 64))
    with pytest.raises(UsageError, match=rf"has sha256 {entry.sha256[:12]}\.\.\., not the "
                                         r"pinned 000000000000\.\.\.; reinstall"):
        resolve_checkpoint("pretrained:aliked_lightglue")
    monkeypatch.setitem(PRETRAINED, "gone", dataclasses.replace(entry, file="gone.ckpt"))
    with pytest.raises(UsageError, match="gone.ckpt is missing"):
        resolve_checkpoint("pretrained:gone")


def test_paths_still_resolve_as_paths(tmp_path: Path) -> None:
    with pytest.raises(FileNotFoundError, match="checkpoint not found: .*nope.ckpt"):
        resolve_checkpoint(tmp_path / "nope.ckpt")
    f = tmp_path / "x.ckpt"
    f.write_bytes(b"")
    assert resolve_checkpoint(str(f)) == f


def test_export_round_trip(tmp_path: Path, save_checkpoint) -> None:
    head = {"_target_": "twoview.models.GeometryHead", "iterations": 1,
            "g_init": {"_target_": "twoview.models.WeightNet", "in_channels": 8, "widths": [8]},
            "g_ref": {"_target_": "twoview.models.WeightNet", "in_channels": 10, "widths": [8]},
            "solver": {"_target_": "twoview.models.IHLSSolver", "max_iters": 20, "tol": 1e-6}}
    torch.manual_seed(0)
    module = GeometryHeadModule(head, {"_target_": "twoview.losses.TwoViewLoss"})
    run = tmp_path / "run"
    src = save_checkpoint(module, run / "checkpoints" / "epoch000.ckpt")
    (run / "run_record.json").write_text(json.dumps({"git_commit": "a" * 40, "seed": 3}))
    proc = subprocess.run(
        [sys.executable, "scripts/export_pretrained.py", str(src), "--name", "tiny",
         "--matcher", "sift", "--command", "python train.py seed=3",
         "--out-dir", str(tmp_path / "out")],
        cwd=ROOT, capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, proc.stderr[-2000:]
    out = tmp_path / "out" / "tiny.ckpt"
    digest = proc.stdout.strip().rsplit("sha256 ", 1)[1]
    assert digest == file_sha256(out)
    ckpt = torch.load(out, map_location="cpu", weights_only=True)
    assert set(ckpt) == {"state_dict", "hyper_parameters", METADATA_KEY}
    assert ckpt[METADATA_KEY]["seed"] == 3 and ckpt[METADATA_KEY]["commit"] == "a" * 40
    est = build("learned", ckpt=str(out))
    for key, value in module.head.state_dict().items():
        assert torch.equal(value, est.head.state_dict()[key]), key


def test_eval_config_takes_a_pretrained_name() -> None:
    from hydra import compose, initialize_config_dir
    with initialize_config_dir(config_dir=str(ROOT / "conf"), version_base="1.3"):
        cfg = compose(config_name="eval", overrides=[
            "estimator=learned", "ckpt=pretrained:aliked_lightglue",
            "+checkpoints={learned@x: 'pretrained:aliked_lightglue'}"])
    assert cfg.ckpt == "pretrained:aliked_lightglue"
    assert cfg.checkpoints["learned@x"] == "pretrained:aliked_lightglue"


REAL_PAIRS = ROOT / ".." / "shared" / "data" / "real_pairs" / "strecha_dev"


@pytest.mark.slow  # two real pairs matched at 1536 x 1024 on CPU
@pytest.mark.skipif(not REAL_PAIRS.is_dir(), reason=f"real pairs not found at {REAL_PAIRS}")
@pytest.mark.parametrize("matcher", ["aliked_lightglue", "sift"])
def test_eval_on_real_pairs_with_the_shipped_head_needs_no_training(
        tmp_path: Path, matcher: str) -> None:
    # the issue's acceptance command, from a clean home (no match cache, no trained head)
    env = {"HOME": str(tmp_path / "home"), "WANDB_MODE": "offline", "HYDRA_FULL_ERROR": "0",
           "PATH": "/usr/bin:/bin"}
    out = tmp_path / "eval"
    proc = subprocess.run(
        [sys.executable, "eval.py", "benchmark=pairs", f"data.root={REAL_PAIRS}",
         f"matcher={matcher}", "estimator=learned", f"ckpt=pretrained:{matcher}",
         "benchmark.max_pairs=2", "progress=false", "num_threads=2", f"hydra.run.dir={out}"],
        cwd=ROOT, env=env, capture_output=True, text=True, timeout=600)
    assert proc.returncode == 0, proc.stderr[-3000:]
    result = json.loads((out / "results.json").read_text())
    assert result["estimator"] == "learned" and result["n_pairs"] == 2
    assert result["failures"] == 0
    # these are easy LIDAR-accurate pairs: a head that reads the wrong tau or a broken
    # matcher lands far from the ground truth
    assert max(max(p["err_R"], p["err_t"]) for p in result["per_pair"]) < 5.0
