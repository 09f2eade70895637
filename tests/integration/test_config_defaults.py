"""One source of defaults: every ``_target_`` in conf/ agrees with the callable it names.

Each YAML file under conf/ is read as written (no composition, no interpolation) and every
mapping with a ``_target_`` in it, at any depth, is checked:

* the target imports, and each key it sets is a parameter of the target (or of whatever
  takes its ``**kwargs``); ``twoview.estimators.build`` configs are checked against the
  registered factory ``ESTIMATORS[name]``;
* in the files that define a component (every group but :data:`OVERRIDE_GROUPS`), a key set
  to a literal (number, string, bool, null or a list of those) that differs from the
  Python default of twoview's own code is a disagreement when every component config of
  that target sets the key to that same value: then the default is written twice, once in
  each place, and the Python one is used by no config. A key the configs set differently
  (``split: val`` and ``split: test``; an option that leaves it unset counts as the Python
  default) is a choice per option, not a default. A parameter without a default, and a
  key set by interpolation, leave the YAML as the one place the value is written.

Third-party targets (Lightning, Hydra, Optuna) are checked for their parameters only: their
defaults are not written in this project. The override groups (experiments, trainers,
sweeps, stages, debug presets, Hydra settings) change settings for one run on purpose; their
targets are checked for their parameters only, too.
"""

from __future__ import annotations

import functools
import inspect
import sys
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest
from hydra.utils import get_object
from omegaconf import OmegaConf
from optional_extras import extra_providing, missing_extra

import twoview  # noqa: F401  (registers the resolvers the configs use)
from twoview.estimators import ESTIMATORS

ROOT = Path(__file__).resolve().parents[2]
YAMLS = sorted(p.relative_to(ROOT).as_posix() for p in (ROOT / "conf").rglob("*.yaml"))

OVERRIDE_GROUPS = ("experiment", "hparams_search", "debug", "stage", "trainer", "hydra")
"""conf/<group>/ whose files override settings for one run: no default comparison."""

OWNED_ELSEWHERE: set[str] = set()
"""Files whose disagreements the learned-pipeline refactor fixes (in its classes or its
configs): expected to fail until then."""

HYDRA_KEYS = {"_target_", "_recursive_", "_convert_", "_partial_", "_args_"}
KWARGS_GO_TO = {"twoview.data.SyntheticTwoView": "twoview.data.synthetic.SyntheticConfig"}
"""Where a target's ``**kwargs`` go, when it is neither a classmethod forwarding them to its
class nor a twoview class forwarding them to its parent class."""

_UNSET = object()  # a key set by interpolation: its value is written elsewhere


def _targets(node: Any, where: str = "") -> Iterator[tuple[str, dict[str, Any]]]:
    """Every (key path, mapping) with a ``_target_`` in ``node``, at any depth."""
    if isinstance(node, dict):
        if "_target_" in node:
            yield where, node
        for key, value in node.items():
            yield from _targets(value, f"{where}.{key}" if where else str(key))
    elif isinstance(node, list):
        for i, item in enumerate(node):
            yield from _targets(item, f"{where}[{i}]")


def _is_literal(value: Any) -> bool:
    """A value written out in the YAML: no ``${...}`` interpolation, no ``???``, no mapping."""
    if isinstance(value, list):
        return all(_is_literal(v) for v in value)
    if isinstance(value, str):
        return "${" not in value and value != "???"
    return value is None or isinstance(value, bool | int | float)


def _same(yaml_value: Any, default: Any) -> bool:
    """Equal as YAML values: tuples are lists, a bool is no number, 1 is 1.0."""
    if isinstance(default, tuple):
        default = list(default)
    if isinstance(yaml_value, list) or isinstance(default, list):
        return (isinstance(yaml_value, list) and isinstance(default, list)
                and len(yaml_value) == len(default)
                and all(_same(a, b) for a, b in zip(yaml_value, default)))
    if isinstance(yaml_value, bool) or isinstance(default, bool):
        return type(yaml_value) is type(default) and yaml_value == default
    numbers = isinstance(yaml_value, int | float) and isinstance(default, int | float)
    return (numbers or type(yaml_value) is type(default)) and yaml_value == default


def _callable(target: str) -> Any:
    """The object ``target`` names; a target from an uninstalled extra skips the test."""
    try:
        return get_object(target)
    except Exception:
        extra = extra_providing(target)
        reason = missing_extra(extra) if extra else None
        if reason:
            pytest.skip(reason)
        raise


def _signature(node: dict[str, Any]) -> tuple[str, dict[str, inspect.Parameter], bool]:
    """``(name, parameters, open)`` of what a config calls; ``open``: it takes ``**kwargs``
    that go nowhere this test can follow, so any key is allowed."""
    target, name = _callable(node["_target_"]), node["_target_"]
    if name == "twoview.estimators.build":
        assert node.get("name") in ESTIMATORS, f"no registered estimator {node.get('name')!r}"
        target, name = ESTIMATORS[node["name"]], f"ESTIMATORS[{node['name']!r}]"
    params = dict(inspect.signature(target).parameters)
    is_open = False
    if any(p.kind is p.VAR_KEYWORD for p in params.values()):
        receiver = None
        if node["_target_"] in KWARGS_GO_TO:
            receiver = get_object(KWARGS_GO_TO[node["_target_"]])
        elif inspect.isclass(getattr(target, "__self__", None)):
            receiver = target.__self__
        elif inspect.isclass(target) and target.__module__.startswith("twoview."):
            receiver = target.__mro__[1]
        if receiver is None:
            is_open = True
        else:
            params.update({n: p for n, p in inspect.signature(receiver).parameters.items()
                           if n not in params})
    params = {n: p for n, p in params.items()
              if n != "self" and p.kind not in (p.VAR_KEYWORD, p.VAR_POSITIONAL)}
    return name, params, is_open


def _load(root: Path, path: str) -> Any:
    return OmegaConf.to_container(OmegaConf.load(root / path), resolve=False)


def _compared(path: str) -> bool:
    return Path(path).relative_to("conf").parts[0] not in OVERRIDE_GROUPS


@functools.cache
def _settings(root: Path) -> dict[tuple[str, str], list[Any]]:
    """(target name, parameter) -> the value of that parameter in each component config of
    the target under ``root``/conf: the literal it sets, the Python default when it sets
    none, or ``_UNSET`` (interpolated)."""
    out: dict[tuple[str, str], list[Any]] = {}
    for path in sorted(p.relative_to(root).as_posix() for p in (root / "conf").rglob("*.yaml")):
        if not _compared(path):
            continue
        for _, node in _targets(_load(root, path)):
            try:
                name, params, _ = _signature(node)
            except BaseException:  # noqa: B036  (reported by the file's own test)
                continue
            for key, param in params.items():
                value = node.get(key, param.default)
                out.setdefault((name, key), []).append(
                    value if key not in node or _is_literal(value) else _UNSET)
    return out


def problems(path: str, root: Path | None = None) -> list[str]:
    """What disagrees in conf file ``path`` (relative to ``root``, the repo), one per line."""
    root = ROOT if root is None else root
    out = []
    for where, node in _targets(_load(root, path)):
        name, params, is_open = _signature(node)
        ours = _compared(path) and node["_target_"].startswith("twoview.")
        at = f"{path}: {where + '.' if where else ''}"
        for key, value in node.items():
            if key in HYDRA_KEYS or (key == "defaults" and not where) or (
                    key == "name" and node["_target_"] == "twoview.estimators.build"):
                continue
            if key not in params:
                if not is_open:
                    out.append(f"{at}{key}: not a parameter of {name}")
                continue
            default = params[key].default
            if not ours or default is inspect.Parameter.empty or not _is_literal(value):
                continue
            seen = _settings(root).get((name, key), [])
            if not _same(value, default) and all(v is not _UNSET and _same(v, value)
                                                 for v in seen):
                out.append(f"{at}{key}: YAML {value!r}, but {name} defaults to {default!r} "
                           f"(and no config uses that default)")
    return out


def _case(path: str) -> Any:
    if path in OWNED_ELSEWHERE:
        return pytest.param(path, marks=pytest.mark.xfail(
            strict=False, reason="owned by the learned-pipeline refactor"))
    return path


@pytest.mark.parametrize("path", [_case(p) for p in YAMLS])
def test_config_agrees_with_its_targets(path: str) -> None:
    found = problems(path)
    assert not found, "config values that disagree with the code:\n  " + "\n  ".join(found)


def test_owned_elsewhere_names_config_files() -> None:
    assert OWNED_ELSEWHERE <= set(YAMLS), sorted(OWNED_ELSEWHERE - set(YAMLS))


def test_the_check_catches_each_kind_of_disagreement(tmp_path: Path) -> None:
    """What the check prints for a doubled default, an unknown key and a nested target,
    and what it lets pass: a choice per option, an interpolation, an override file."""
    (tmp_path / "conf" / "loss").mkdir(parents=True)
    (tmp_path / "conf" / "experiment").mkdir()
    loss = "_target_: twoview.losses.TwoViewLoss\n"
    (tmp_path / "conf" / "loss" / "a.yaml").write_text(
        f"{loss}lambda_rot: 3.0\nepi_clamp: 20.0\nlambda_epi: ${{x}}\n"
        "nested:\n  _target_: twoview.estimators.build\n  name: ihls\n  p: 0.5\n  bogus: 1\n")
    (tmp_path / "conf" / "loss" / "b.yaml").write_text(f"{loss}lambda_rot: 3.0\n")
    (tmp_path / "conf" / "loss" / "c.yaml").write_text(f"{loss}lambda_rot: 3.0\nepi_clamp: 30.0\n")
    (tmp_path / "conf" / "experiment" / "x.yaml").write_text(
        f"loss:\n  {loss}  lambda_rot: 4.0\n  typo: 1\n")
    assert problems("conf/loss/a.yaml", tmp_path) == [
        "conf/loss/a.yaml: lambda_rot: YAML 3.0, but twoview.losses.TwoViewLoss defaults "
        "to 10.0 (and no config uses that default)",
        "conf/loss/a.yaml: nested: not a parameter of twoview.losses.TwoViewLoss",
        "conf/loss/a.yaml: nested.bogus: not a parameter of ESTIMATORS['ihls']",
    ]
    assert [line.split(":")[1] for line in problems("conf/loss/c.yaml", tmp_path)] == [
        " lambda_rot"]  # epi_clamp: 20, 30 and the default 50 in b.yaml, a choice per option
    assert problems("conf/experiment/x.yaml", tmp_path) == [
        "conf/experiment/x.yaml: loss.typo: not a parameter of twoview.losses.TwoViewLoss"]


@pytest.mark.parametrize("yaml_value, default, same", [
    (1, 1.0, True), (1.0e-6, 1e-6, True), (True, 1, False), ([240, 320], (240, 320), True),
    ([1, 2], (1, 2, 3), False), (None, None, True), ("a", "b", False), (0, None, False),
])
def test_literal_comparison(yaml_value: Any, default: Any, same: bool) -> None:
    assert _same(yaml_value, default) is same


def test_a_target_of_a_missing_extra_skips(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setitem(sys.modules, "hydra_plugins.hydra_optuna_sweeper", None)
    with pytest.raises(pytest.skip.Exception, match=r'pip install -e "\.\[optuna\]"'):
        _callable("hydra_plugins.hydra_optuna_sweeper.optuna_sweeper.OptunaSweeper")
