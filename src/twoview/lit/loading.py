"""Load any trained twoview LightningModule checkpoint that carries a geometry head."""

from __future__ import annotations

from pathlib import Path

import lightning as L
import torch


def load_head_module(path: str | Path, map_location: str | torch.device = "cpu"
                     ) -> L.LightningModule:
    """A GeometryHeadModule or EndToEndModule from its checkpoint (chosen by its hparams).

    Both expose ``.head`` and ``hparams.inlier_threshold``; an end-to-end checkpoint
    (hparams with a ``matcher``) also carries the trained matcher.

    Raises:
        FileNotFoundError: if ``path`` does not exist.
        ValueError: if the checkpoint is a matcher-only (MatcherModule) checkpoint.
    """
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"checkpoint not found: {path}")
    hparams = torch.load(path, map_location="cpu", weights_only=True).get(
        "hyper_parameters", {})
    if "matcher" in hparams and "model" not in hparams:
        raise ValueError(f"{path} is a matcher checkpoint (MatcherModule): it has no "
                         "geometry head; use it as matcher weights instead")
    if "matcher" in hparams:
        from twoview.lit.end2end import EndToEndModule

        return EndToEndModule.load_from_checkpoint(str(path), map_location=map_location)
    from twoview.lit.geometry_head import GeometryHeadModule

    return GeometryHeadModule.load_from_checkpoint(str(path), map_location=map_location)
