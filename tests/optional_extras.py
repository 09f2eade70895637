"""Which optional extras of pyproject.toml are installed, for tests that need one.

``from optional_extras import needs_extra`` works in every test module: pytest puts tests/
on ``sys.path`` when it loads tests/conftest.py (no ``__init__.py`` files, prepend mode).

Example:
    >>> @needs_extra("slurm")
    ... def test_slurm_launcher_composes(): ...
"""

from __future__ import annotations

import importlib.util
from typing import Any

import pytest

EXTRAS: dict[str, tuple[str, ...]] = {
    "optuna": ("hydra_plugins.hydra_optuna_sweeper", "optuna"),
    "slurm": ("hydra_plugins.hydra_submitit_launcher", "submitit"),
    "superansac": ("pysuperansac",),
}
"""Extra of ``[project.optional-dependencies]`` -> the modules it installs."""

ESTIMATOR_EXTRAS: dict[str, str] = {"superansac": "superansac"}
"""Registered estimator -> the extra it needs to be built."""


def module_available(name: str) -> bool:
    """Whether module ``name`` can be imported, without importing it.

    ``importlib.util.find_spec("a.b")`` imports ``a`` first and raises ModuleNotFoundError
    when ``a`` is missing (``hydra_plugins`` is a namespace that only Hydra's plugins
    create); here that is a plain False.
    """
    try:
        return importlib.util.find_spec(name) is not None
    except (ModuleNotFoundError, ValueError):  # ValueError: a module whose __spec__ is None
        return False


def missing_extra(extra: str) -> str | None:
    """A skip reason naming the install command when ``extra`` is not installed, else None."""
    missing = [m for m in EXTRAS[extra] if not module_available(m)]
    if not missing:
        return None
    return (f"needs the '{extra}' extra ({', '.join(missing)} missing): "
            f'pip install -e ".[{extra}]"')


def extra_providing(module: str) -> str | None:
    """The extra whose modules include ``module`` or a parent of it (a dotted object name
    works too), else None."""
    for extra, modules in EXTRAS.items():
        if any(module == m or module.startswith(f"{m}.") for m in modules):
            return extra
    return None


def needs_extra(extra: str) -> pytest.MarkDecorator:
    """A ``skipif`` mark: skip unless ``extra`` is installed, saying how to install it."""
    reason = missing_extra(extra)
    return pytest.mark.skipif(reason is not None, reason=reason or "")


def estimator_param(name: str) -> Any:
    """``name`` as a pytest param, skipped unless the extra its estimator needs is installed."""
    extra = ESTIMATOR_EXTRAS.get(name)
    return pytest.param(name, marks=needs_extra(extra)) if extra else name
