"""Trained heads shipped with twoview, named ``pretrained:<name>`` wherever a checkpoint goes.

    python eval.py benchmark=pairs data.root=DIR matcher=aliked_lightglue estimator=learned \\
        ckpt=pretrained:aliked_lightglue
    build("learned", ckpt="pretrained:aliked_lightglue")

Each shipped file lies in the package (``twoview/pretrained/<name>.ckpt``) and is pinned by
its sha256 here, so a corrupted or swapped file is refused before ``torch.load`` (which
runs with ``weights_only=True``). A file holds the head's weights, the module's
hyper-parameters (the head's ``_target_`` config with its tau schema, so a head refuses
the tau of another matcher) and ``twoview_pretrained``: the metadata that the command
``twoview-pretrained`` prints (training command, commit, seed, validation
AUC). ``scripts/export_pretrained.py`` writes a file from a training checkpoint and
prints its registry entry.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from importlib import resources
from pathlib import Path

import torch

from twoview.data.match_cache_build import file_sha256
from twoview.errors import UsageError

__all__ = ["PREFIX", "PRETRAINED", "PretrainedHead", "pretrained_for_matcher",
           "resolve_checkpoint"]

PREFIX = "pretrained:"
METADATA_KEY = "twoview_pretrained"
"""The checkpoint entry that holds a shipped head's metadata."""


@dataclass(frozen=True)
class PretrainedHead:
    """One shipped head: its file in ``twoview/pretrained``, the file's sha256, and the
    matcher whose tau it reads."""

    file: str
    sha256: str
    matcher: str


PRETRAINED: dict[str, PretrainedHead] = {
    "aliked_lightglue": PretrainedHead(
        file="aliked_lightglue.ckpt",
        sha256="db6a2e338b585a4745db0600e818d18c434c3ee22dfcc8b4cf0f434e38165735",
        matcher="aliked_lightglue"),
    "disk_lightglue": PretrainedHead(
        file="disk_lightglue.ckpt",
        sha256="086fa78a574e31d6517e3265258d0fb73e93e1f7a754d0f73f271ea02ba08cd0",
        matcher="disk_lightglue"),
    "sift": PretrainedHead(
        file="sift.ckpt",
        sha256="97c745eadd2371d55249007c3c2c2b2a56ce8048f31aefd314d90b26550432cc",
        matcher="sift"),
}


def pretrained_path(name: str) -> Path:
    """The verified file of the shipped head ``name``.

    Raises:
        UsageError: when no head has that name, or the file is missing or its sha256
            differs from the pinned one.
    """
    entry = PRETRAINED.get(name)
    if entry is None:
        raise UsageError(f"{PREFIX}{name}: no shipped head of that name; shipped: "
                         f"{', '.join(PREFIX + n for n in sorted(PRETRAINED))}")
    path = Path(str(resources.files("twoview") / "pretrained" / entry.file))
    if not path.is_file():
        raise UsageError(f"{PREFIX}{name}: the shipped file {path} is missing; reinstall "
                         "twoview (pip install -e .)")
    found = file_sha256(path)
    if found != entry.sha256:
        raise UsageError(f"{PREFIX}{name}: {path} has sha256 {found[:12]}..., not the pinned "
                         f"{entry.sha256[:12]}...; reinstall twoview")
    return path


def pretrained_for_matcher(matcher: str) -> str | None:
    """``pretrained:<name>`` of the shipped head that reads ``matcher``'s tau, or None."""
    names = sorted(n for n, entry in PRETRAINED.items() if entry.matcher == matcher)
    return PREFIX + names[0] if names else None


def resolve_checkpoint(ckpt: str | Path) -> Path:
    """A checkpoint argument as a file: ``pretrained:<name>`` (verified) or a path.

    Raises:
        FileNotFoundError: when a path is not a file.
        UsageError: for an unknown or corrupted ``pretrained:`` name.
    """
    text = str(ckpt)
    if text.startswith(PREFIX):
        return pretrained_path(text[len(PREFIX):])
    path = Path(ckpt)
    if not path.is_file():
        raise FileNotFoundError(f"checkpoint not found: {path}")
    return path


def main() -> None:
    """Print every shipped head's metadata as JSON."""
    out = {}
    for name in sorted(PRETRAINED):
        ckpt = torch.load(pretrained_path(name), map_location="cpu", weights_only=True)
        out[PREFIX + name] = ckpt.get(METADATA_KEY, {})
    print(json.dumps(out, indent=2))
