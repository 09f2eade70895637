"""Usage errors end an entry point with one line; a bug keeps its traceback."""

from __future__ import annotations

import os
import subprocess
import sys
from collections.abc import Callable
from pathlib import Path

import pytest
from hydra.errors import InstantiationException
from omegaconf import OmegaConf

from twoview import errors, runner
from twoview.errors import UsageError, one_line_errors
from twoview.estimators import build
from twoview.estimators.opencv import MagsacPxEstimator
from twoview.runner import build_estimator

ROOT = Path(__file__).resolve().parents[2]


def _exit_line(fn: Callable[..., object], *args: object) -> str:
    with pytest.raises(SystemExit) as info, one_line_errors("eval.py"):
        fn(*args)
    message = str(info.value.code)
    assert message.startswith("eval.py: ") and "\n" not in message, message
    return message


def _raise(err: BaseException) -> None:
    raise err


@pytest.fixture(autouse=True)
def _no_full_error(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.delenv("HYDRA_FULL_ERROR", raising=False)


def test_usage_error_lives_below_every_layer() -> None:
    assert runner.UsageError is errors.UsageError and issubclass(UsageError, ValueError)


def test_bad_settings_unknown_names_and_missing_files_are_one_line(tmp_path: Path) -> None:
    bad = OmegaConf.create({"_target_": "twoview.estimators.build", "name": "magsac_px",
                            "threshold_px": 0.0})
    with pytest.raises(UsageError, match="threshold_px must be > 0"):  # not Hydra's wrapper
        build_estimator(bad)
    assert _exit_line(build_estimator, bad) == "eval.py: threshold_px must be > 0, got 0.0"
    assert "unknown estimator 'nope'" in _exit_line(build, "nope")
    missing = tmp_path / "missing.ckpt"
    line = _exit_line(build_estimator, OmegaConf.create(
        {"_target_": "twoview.estimators.build", "name": "dfe", "ckpt": str(missing)}))
    assert str(missing) in line
    assert str(tmp_path / "x.npz") in _exit_line(_raise, FileNotFoundError(tmp_path / "x.npz"))


def test_an_unset_required_setting_is_one_line() -> None:
    cfg = OmegaConf.create({"data": {"root": "???"}})
    assert "a required setting is missing" in _exit_line(lambda: cfg.data.root)


def test_a_loader_workers_usage_error_is_its_message() -> None:
    copy = UsageError("Caught UsageError in DataLoader worker process 0.\nOriginal Traceback "
                      "(most recent call last):\n  File \"x.py\", line 1, in f\n"
                      "twoview.errors.UsageError: /d/a.h5: depth is 3x4, its image is 6x8")
    assert _exit_line(_raise, copy) == "eval.py: /d/a.h5: depth is 3x4, its image is 6x8"


@pytest.mark.parametrize("bug", [ValueError("a bug deep down"), RuntimeError("a bug"),
                                 TypeError("a bug")])
def test_a_bug_keeps_its_traceback(monkeypatch: pytest.MonkeyPatch,
                                   bug: BaseException) -> None:
    cfg = OmegaConf.create({"_target_": "twoview.estimators.build", "name": "magsac_px"})

    def broken(self: MagsacPxEstimator, *args: object, **kwargs: object) -> None:
        raise bug

    monkeypatch.setattr(MagsacPxEstimator, "__init__", broken)
    with pytest.raises(InstantiationException) as info, one_line_errors("eval.py"):
        build_estimator(cfg)
    assert info.value.__cause__ is bug
    with pytest.raises(type(bug)), one_line_errors("eval.py"):
        _raise(bug)


def test_hydra_full_error_keeps_the_traceback_of_usage_errors(
        monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv("HYDRA_FULL_ERROR", "1")
    with pytest.raises(UsageError), one_line_errors("eval.py"):
        build("nope")


_EVAL = """
import runpy, sys
import twoview.runner
def bug(*args, **kwargs):
    raise {kind}("a bug in the evaluation")
twoview.runner.evaluate = bug
sys.argv = ["eval.py", "estimator=lsq", "benchmark.max_pairs=1", "progress=false",
            "hydra.run.dir=" + sys.argv[1]]
runpy.run_path("eval.py", run_name="__main__")
"""


@pytest.mark.slow
@pytest.mark.parametrize("kind", ["ValueError", "RuntimeError"])
def test_eval_py_prints_the_traceback_of_a_bug(tmp_path: Path, kind: str) -> None:
    env = dict(os.environ, WANDB_MODE="offline", HYDRA_FULL_ERROR="0", OMP_NUM_THREADS="1")
    proc = subprocess.run([sys.executable, "-c", _EVAL.format(kind=kind), str(tmp_path)],
                          cwd=ROOT, env=env, text=True, capture_output=True, timeout=240)
    assert proc.returncode != 0
    assert "Traceback (most recent call last)" in proc.stderr, proc.stderr[-3000:]
    assert f"{kind}: a bug in the evaluation" in proc.stderr
