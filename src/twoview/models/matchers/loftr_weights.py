"""Reading LoFTR checkpoints: the official, kornia and twoview layouts, weights-only."""

from __future__ import annotations

import pickle
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import torch
from torch import Tensor

from twoview.errors import UsageError

__all__ = ["convert_state_dict", "read_state_dict"]

_PREFIXES = ("matcher.", "loftr.")


def convert_state_dict(checkpoint: Mapping[str, Any]) -> dict[str, Tensor]:
    """Normalise a LoFTR checkpoint to kornia's ``LoFTR.state_dict()`` key layout.

    Args:
        checkpoint: an official checkpoint ``{'state_dict': {'matcher.<key>': tensor}}``, a
            kornia state dict ``{'<key>': tensor}``, a :class:`LoFTRMatcher` state dict
            (keys prefixed ``loftr.``), or a twoview Lightning checkpoint (MatcherModule /
            EndToEndModule: ``matcher.loftr.<key>`` next to other sub-modules, e.g.
            ``head.*``; only the matcher's entries are kept).

    Returns:
        dict of kornia keys to tensors (the prefixes ``matcher.`` and ``loftr.`` removed).

    Raises:
        ValueError: when the checkpoint is not a mapping of names to tensors.
    """
    sd = checkpoint.get("state_dict", checkpoint) if isinstance(checkpoint, Mapping) else None
    if not isinstance(sd, Mapping):
        raise UsageError(f"LoFTR checkpoint: expected a state dict (mapping), got {type(sd)}")
    if any(str(k).startswith("matcher.loftr.") for k in sd):  # a twoview module checkpoint
        sd = {k: v for k, v in sd.items() if str(k).startswith("matcher.loftr.")}
    out: dict[str, Tensor] = {}
    for key, value in sd.items():
        if not isinstance(value, Tensor):
            raise UsageError(f"LoFTR checkpoint: entry {key!r} is {type(value).__name__}, "
                             "not a tensor")
        name = str(key)
        for prefix in _PREFIXES:
            if name.startswith(prefix):
                name = name[len(prefix):]
        out[name] = value
    return out


def read_state_dict(path: str | Path, config: str) -> dict[str, Tensor]:
    """The kornia-layout state dict in the LoFTR checkpoint ``path``, for model ``config``.

    The file is read with ``torch.load(path, map_location="cpu", weights_only=True)``.

    Raises:
        FileNotFoundError: when ``path`` is not a file (the message names it).
        ValueError: when the file name names the other model (``indoor`` / ``outdoor``),
            or the file is not a weights-only pickle of a state dict.
    """
    if not Path(path).is_file():
        raise FileNotFoundError(f"LoFTR weights not found: {path}")
    # the two official models share one architecture: only the file name tells them apart
    other = "outdoor" if config.startswith("indoor") else "indoor"
    if other in Path(path).name.lower():
        raise UsageError(f"LoFTR weights {str(path)!r} are named for the {other} model but "
                         f"config is {config!r} (MegaDepth: outdoor, ScanNet: indoor)")
    try:
        ckpt = torch.load(path, map_location="cpu", weights_only=True)
    except pickle.UnpicklingError as exc:
        raise UsageError(
            f"refusing to load LoFTR checkpoint {str(path)!r}: it is not a weights-only "
            "file (torch.load(weights_only=True) rejected it; it holds Python objects "
            f"other than tensors and plain containers): {exc}") from exc
    return convert_state_dict(ckpt)
