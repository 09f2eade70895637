"""The optional-extras helper says "not installed" for a missing parent package, never raises."""

from __future__ import annotations

import importlib.abc
import importlib.util
import sys
from pathlib import Path

import pytest
from optional_extras import EXTRAS, missing_extra, module_available, needs_extra

ROOT = Path(__file__).resolve().parents[1]


class _Blocker(importlib.abc.MetaPathFinder):
    """Makes ``hydra_plugins`` (and so every Hydra plugin) look uninstalled."""

    def find_spec(self, name: str, path: object = None, target: object = None) -> None:
        if name == "hydra_plugins" or name.startswith("hydra_plugins."):
            raise ModuleNotFoundError(f"No module named {name!r}", name=name)
        return None


@pytest.fixture
def no_hydra_plugins(monkeypatch: pytest.MonkeyPatch) -> None:
    for name in [n for n in sys.modules if n.split(".")[0] == "hydra_plugins"]:
        monkeypatch.delitem(sys.modules, name)
    monkeypatch.setattr(sys, "meta_path", [_Blocker(), *sys.meta_path])


def test_a_missing_parent_package_is_false_not_an_error() -> None:
    assert module_available("importlib.util")
    assert not module_available("twoview_no_such_package.child")
    with pytest.raises(ModuleNotFoundError):
        importlib.util.find_spec("twoview_no_such_package.child")


def test_without_hydra_plugins_the_slurm_tests_skip(no_hydra_plugins: None) -> None:
    with pytest.raises(ModuleNotFoundError):  # what the plain find_spec check ran into
        importlib.util.find_spec("hydra_plugins.hydra_submitit_launcher")
    assert not module_available("hydra_plugins.hydra_submitit_launcher")
    reason = missing_extra("slurm")
    assert reason is not None and 'pip install -e ".[slurm]"' in reason
    mark = needs_extra("slurm").mark
    assert mark.name == "skipif" and mark.args == (True,) and mark.kwargs["reason"] == reason


def test_the_extras_are_those_of_pyproject() -> None:
    tomllib = pytest.importorskip("tomllib")
    extras = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"][
        "optional-dependencies"]
    assert set(EXTRAS) <= set(extras), sorted(set(EXTRAS) - set(extras))
