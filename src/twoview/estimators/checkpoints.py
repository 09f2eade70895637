"""The trained heads of twoview's Lightning checkpoints, read without the Lightning modules.

A ``GeometryHeadModule`` or ``EndToEndModule`` checkpoint (``trainer.save_checkpoint``) is
a dict with ``hyper_parameters``, plain data whose ``model`` entry is the head's
``_target_`` config, and ``state_dict``, whose ``head.*`` entries are the head's weights.
:func:`head_from_checkpoint` rebuilds the head from those two, so the estimators (and the
end-to-end module's ``head_weights``) load heads without importing :mod:`twoview.lit`.
Every problem with the file is a one-line error naming it: FileNotFoundError when it is
missing, :class:`~twoview.errors.UsageError` (a ValueError) when it cannot be used.

Example:
    >>> head, hparams = head_from_checkpoint("outputs/.../checkpoints/best.ckpt")
    >>> hparams["inlier_threshold"]
    0.5
"""

from __future__ import annotations

from collections.abc import Mapping
from pathlib import Path
from typing import Any

import torch
from hydra.utils import instantiate
from torch import Tensor, nn

from twoview.errors import UsageError
from twoview.estimators.pretrained import resolve_checkpoint

__all__ = ["head_from_checkpoint", "head_state_dict", "read_checkpoint"]


def _first_line(err: BaseException) -> str:
    """``Type: first sentence`` of an exception (torch's load errors run to many lines)."""
    lines = str(err).strip().splitlines()
    if not lines:
        return type(err).__name__
    return f"{type(err).__name__}: {lines[0].split('. ')[0].rstrip('.')}"


def read_checkpoint(path: str | Path) -> dict[str, Any]:
    """The dict of a Lightning checkpoint file, loaded with ``weights_only=True`` on the CPU.

    Args:
        path: the checkpoint file, or ``pretrained:<name>`` for a shipped head
            (:mod:`twoview.estimators.pretrained`).

    Returns:
        The checkpoint dict; it has a ``state_dict`` dict.

    Raises:
        FileNotFoundError: if ``path`` is not a file.
        UsageError: for an unknown or corrupted ``pretrained:`` name; naming the file,
            when it cannot be read as a PyTorch checkpoint
            (corrupt, truncated or not a checkpoint) or holds no ``state_dict``.
    """
    path = resolve_checkpoint(path)
    try:
        ckpt = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as err:  # torch raises RuntimeError, UnpicklingError, EOFError, KeyError...
        raise UsageError(f"{path}: not a readable checkpoint, the file is corrupt or truncated "
                         f"({_first_line(err)})") from err
    if not isinstance(ckpt, dict) or not isinstance(ckpt.get("state_dict"), Mapping):
        raise UsageError(f"{path}: not a Lightning checkpoint (no 'state_dict' dict)")
    return ckpt


def head_state_dict(path: str | Path, ckpt: Mapping[str, Any] | None = None
                    ) -> dict[str, Tensor]:
    """The ``head.*`` weights of a checkpoint, with the ``head.`` prefix removed.

    Args:
        path: the checkpoint file (read unless ``ckpt`` is given; named in errors).
        ckpt: its dict, when already read.

    Raises:
        FileNotFoundError, UsageError: see :func:`read_checkpoint`; UsageError also when the
            checkpoint holds no ``head.*`` weights.
    """
    state = (read_checkpoint(path) if ckpt is None else ckpt)["state_dict"]
    head = {k[len("head."):]: v for k, v in state.items() if k.startswith("head.")}
    if not head:
        raise UsageError(f"{path}: the checkpoint holds no 'head.*' weights")
    return head


def head_from_checkpoint(path: str | Path, device: str | torch.device = "cpu"
                         ) -> tuple[nn.Module, dict[str, Any]]:
    """The trained head of a GeometryHeadModule / EndToEndModule checkpoint, and its hparams.

    The head is built from ``hyper_parameters["model"]`` and loads the ``head.*`` weights
    strictly; it is returned in eval mode on ``device``.

    Args:
        path: the checkpoint file.
        device: where the head goes.

    Returns:
        ``(head, hyper_parameters)``; the hparams hold e.g. ``inlier_threshold`` and the
        polish settings the module validated with.

    Raises:
        FileNotFoundError: if ``path`` is not a file.
        UsageError: naming the file, when it is unreadable, is a matcher-only
            (MatcherModule) checkpoint, has no head config, or its weights do not fit the
            head that config builds.
    """
    ckpt = read_checkpoint(path)
    hparams = ckpt.get("hyper_parameters") or {}
    if not isinstance(hparams, Mapping):
        raise UsageError(f"{path}: 'hyper_parameters' is not a dict")
    model = hparams.get("model")
    if model is None and "matcher" in hparams:
        raise UsageError(f"{path} is a matcher checkpoint (MatcherModule): it has no "
                         "geometry head; use it as matcher weights instead")
    if not isinstance(model, Mapping) or "_target_" not in model:
        raise UsageError(f"{path}: not a geometry-head checkpoint (no '_target_' config in "
                         "hyper_parameters.model)")
    try:
        head = instantiate(dict(model))
    except Exception as err:  # hydra wraps every constructor error in InstantiationException
        raise UsageError(f"{path}: cannot build the head of hyper_parameters.model "
                         f"({_first_line(err)})") from err
    if not isinstance(head, nn.Module):
        raise UsageError(f"{path}: hyper_parameters.model builds a {type(head).__name__}, "
                         "not a torch module")
    try:
        head.load_state_dict(head_state_dict(path, ckpt), strict=True)
    except RuntimeError as err:
        raise UsageError(f"{path}: the head weights do not fit the head of "
                         f"hyper_parameters.model ({_first_line(err)})") from err
    return head.to(device).eval(), dict(hparams)
