"""estimators.checkpoints: heads rebuilt from Lightning checkpoints without twoview.lit, and a
one-line error naming the file for every unreadable checkpoint (random bytes, truncated)."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import torch
from hydra import compose, initialize_config_dir

from twoview.errors import UsageError, one_line_errors
from twoview.estimators import build
from twoview.estimators.checkpoints import head_from_checkpoint, head_state_dict, read_checkpoint
from twoview.lit import GeometryHeadModule
from twoview.models import GeometryHead
from twoview.runner import build_estimator

ROOT = Path(__file__).resolve().parents[2]
HEAD = {
    "_target_": "twoview.models.GeometryHead", "iterations": 1,
    "g_init": {"_target_": "twoview.models.WeightNet", "in_channels": 8, "widths": [8]},
    "g_ref": {"_target_": "twoview.models.WeightNet", "in_channels": 10, "widths": [8]},
    "solver": {"_target_": "twoview.models.IHLSSolver", "max_iters": 20, "tol": 1e-6},
}
TWG = {"_target_": "twoview.losses.TwoViewLoss"}


@pytest.fixture(scope="module")
def saved(tmp_path_factory: pytest.TempPathFactory,
          save_checkpoint) -> tuple[GeometryHeadModule, Path]:
    torch.manual_seed(0)
    module = GeometryHeadModule(HEAD, TWG, estimator={"inlier_threshold": 0.4})
    return module, save_checkpoint(module, tmp_path_factory.mktemp("ckpt") / "head.ckpt")


def _random_bytes(path: Path) -> Path:
    path.write_bytes(np.random.default_rng(0).bytes(4096))
    return path


def _truncated(src: Path, path: Path) -> Path:
    data = src.read_bytes()
    path.write_bytes(data[: len(data) // 2])
    return path


def test_head_from_checkpoint_rebuilds_the_trained_head(saved: tuple) -> None:
    module, path = saved
    head, hparams = head_from_checkpoint(path)
    assert isinstance(head, GeometryHead) and not head.training
    assert hparams["estimator"] == {"inlier_threshold": 0.4}
    state = module.head.state_dict()
    assert state.keys() == head.state_dict().keys()
    for key, value in state.items():
        assert torch.equal(value, head.state_dict()[key]), key
    est = build("learned", ckpt=str(path))  # the estimator's own defaults, one source
    assert est.inlier_threshold == 0.5 and est.checkpoint == str(path)


@pytest.mark.parametrize("kind", ["random", "truncated", "empty"])
def test_unreadable_checkpoint_is_a_one_line_error_naming_the_file(
        saved: tuple, tmp_path: Path, kind: str) -> None:
    path = tmp_path / f"{kind}.ckpt"
    if kind == "random":
        _random_bytes(path)
    elif kind == "truncated":
        _truncated(saved[1], path)
    else:
        path.write_bytes(b"")
    for load in (read_checkpoint, head_from_checkpoint, head_state_dict,
                 lambda p: build("learned", ckpt=str(p)), lambda p: build("dfe", ckpt=p),
                 lambda p: build("gradransac", ckpt=p)):
        with pytest.raises(ValueError, match="corrupt or truncated") as info:
            load(path)
        message = str(info.value)
        assert str(path) in message and "\n" not in message, message
        assert "Unsupported operand" not in message


def test_checkpoints_without_a_head_are_refused(saved: tuple, tmp_path: Path) -> None:
    not_ckpt = tmp_path / "list.ckpt"
    torch.save([1, 2, 3], not_ckpt)
    with pytest.raises(ValueError, match=r"list\.ckpt: not a Lightning checkpoint"):
        head_from_checkpoint(not_ckpt)
    matcher = tmp_path / "matcher.ckpt"
    torch.save({"state_dict": {"matcher.w": torch.zeros(1)},
                "hyper_parameters": {"matcher": {"_target_": "x"}}}, matcher)
    with pytest.raises(ValueError, match=r"matcher\.ckpt is a matcher checkpoint"):
        build("learned", ckpt=matcher)
    ckpt = torch.load(saved[1], map_location="cpu", weights_only=True)
    no_head = tmp_path / "no_head.ckpt"
    torch.save({"state_dict": {k: v for k, v in ckpt["state_dict"].items()
                               if not k.startswith("head.")},
                "hyper_parameters": ckpt["hyper_parameters"]}, no_head)
    with pytest.raises(ValueError, match=r"no_head\.ckpt: the checkpoint holds no 'head\.\*'"):
        head_from_checkpoint(no_head)
    wrong = tmp_path / "wrong.ckpt"
    hparams = dict(ckpt["hyper_parameters"])
    hparams["model"] = {**HEAD, "g_init": {**HEAD["g_init"], "widths": [16]}}
    torch.save({**ckpt, "hyper_parameters": hparams}, wrong)
    with pytest.raises(ValueError, match=r"wrong\.ckpt: the head weights do not fit") as info:
        head_from_checkpoint(wrong)
    assert "\n" not in str(info.value)
    with pytest.raises(FileNotFoundError, match=r"missing\.ckpt"):
        read_checkpoint(tmp_path / "missing.ckpt")


def test_eval_config_turns_a_corrupt_checkpoint_into_one_line(tmp_path: Path) -> None:
    path = _random_bytes(tmp_path / "bad.ckpt")
    with initialize_config_dir(config_dir=str(ROOT / "conf"), version_base="1.3"):
        cfg = compose("eval", overrides=["estimator=learned", f"ckpt={path}"])
    with pytest.raises(UsageError, match="bad.ckpt"):
        build_estimator(cfg.estimator)
    with pytest.raises(SystemExit) as info, one_line_errors("eval.py"):
        build_estimator(cfg.estimator)
    message = str(info.value.code)
    assert message.startswith(f"eval.py: {path}: ") and "\n" not in message


@pytest.mark.slow
def test_eval_py_prints_one_line_for_random_bytes(tmp_path: Path) -> None:
    path = _random_bytes(tmp_path / "random.ckpt")
    env = dict(os.environ, WANDB_MODE="offline", HYDRA_FULL_ERROR="0", OMP_NUM_THREADS="1")
    proc = subprocess.run(
        [sys.executable, "eval.py", "estimator=learned", f"ckpt={path}",
         f"hydra.run.dir={tmp_path / 'run'}"],
        cwd=ROOT, env=env, text=True, capture_output=True, timeout=240)
    assert proc.returncode == 1
    lines = (proc.stdout + proc.stderr).strip().splitlines()
    assert len(lines) == 1 and str(path) in lines[0] and "corrupt or truncated" in lines[0], lines
