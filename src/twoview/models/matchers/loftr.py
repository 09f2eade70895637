"""LoFTR (kornia's implementation) as a :class:`Matcher`, with the 4-channel side features.

Side features ``tau`` per match (the shared layout ``[conf, d_2, d_cos, std]``):

0. coarse confidence: the dual-softmax score of the matched coarse cells (kornia's
   ``confidence``, above ``coarse_threshold``);
1. L2 distance ``||f0 - f1||`` of the two matched coarse descriptors. The descriptors are
   the (N, L, C = 256) outputs of the coarse transformer, exactly what kornia's
   ``CoarseMatching`` receives, before its ``1 / sqrt(C)`` scaling; they are not
   unit-normalised, so this channel is not a function of channel 2 alone;
2. cosine distance ``1 - cos(f0, f1)`` of the same descriptors, in [0, 2];
3. fine-level std: kornia's ``FineMatching`` stores ``expec_f = [x, y, std]`` with
   ``std = sum_{x,y} sqrt(clamp(var, 1e-10))`` of the 5x5 fine heatmap, in normalised
   window units ([-1, 1] over the window): the value is read from there.

Schema (:attr:`LoFTRMatcher.tau_schema`): ``loftr.coarse_conf``, ``loftr.coarse_desc_l2``,
``loftr.coarse_desc_cos``, ``loftr.fine_std``.

The coarse descriptors and ``expec_f`` are captured with forward hooks on kornia's
``coarse_matching`` and ``fine_matching`` sub-modules, registered for one call only, so the
kornia model runs unmodified and its state dict stays the official one.

Coordinates: pixel ``(u, v)`` in the frame of the reference LoFTR implementation (kornia's
output as is: a coarse cell sits on pixel ``8 * (col, row)``), the frame the official
evaluation protocol feeds to the pose estimation. Matches of a pair come in the row-major
order of their image-0 coarse cell.

Example:
    >>> m = LoFTRMatcher("outdoor", weights="loftr_outdoor.ckpt")
    >>> out = m(torch.rand(2, 1, 480, 640), torch.rand(2, 1, 480, 640))
    >>> out.tau.shape, out.counts()
    (torch.Size([M, 4]), tensor([m0, m1]))
"""

from __future__ import annotations

import copy
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import torch
import torch.nn.functional as F
from kornia.feature import LoFTR
from kornia.feature.loftr.loftr import default_cfg
from kornia.feature.loftr.utils.coarse_matching import compute_max_candidates
from torch import Tensor, nn

from twoview.errors import UsageError
from twoview.models.matchers.base import Matcher, Matches
from twoview.models.matchers.loftr_weights import read_state_dict

__all__ = ["LOFTR_CONFIGS", "LoFTRMatcher"]

LOFTR_CONFIGS = ("outdoor", "indoor", "indoor_new")
"""Accepted ``config`` names. ``outdoor`` (MegaDepth) and ``indoor`` (ScanNet) share the
architecture of the official checkpoints; ``indoor_new`` is the ScanNet checkpoint retrained
with the fixed positional encoding (``temp_bug_fix=True``)."""

def _side_features(conf: Tensor, desc0: Tensor, desc1: Tensor, std: Tensor) -> Tensor:
    """(M, 4) float32 ``tau = [conf, ||d0 - d1||, 1 - cos(d0, d1), std]`` (module docstring).

    Args:
        conf: (M,) coarse confidences; desc0, desc1: (M, C) matched coarse descriptors;
            std: (M,) fine std. Differentiable in all of them.
    """
    d0, d1 = desc0.float(), desc1.float()
    return torch.stack([
        conf.float(),
        torch.linalg.vector_norm(d0 - d1, dim=1),
        1.0 - F.cosine_similarity(d0, d1, dim=1, eps=1e-12),
        std.float(),
    ], dim=1)


class LoFTRMatcher(Matcher, nn.Module):
    """Kornia's LoFTR with configurable coarse threshold and border removal.

    The kornia model is built offline (``LoFTR(pretrained=None)``, random weights, never
    downloaded). :meth:`train` switches its backbone and transformers but keeps kornia's
    matching heads in evaluation mode: their training branch needs ground-truth supervision
    and runs only inside :meth:`forward_train`. Matching (``__call__``, :meth:`match_raw`)
    runs under ``torch.no_grad`` on the device of the parameters; results come back on the
    CPU. :meth:`forward_train` is the differentiable training forward (with
    :func:`~twoview.models.matchers.loftr_supervision.coarse_supervision` and
    :class:`~twoview.models.matchers.loftr_loss.LoFTRLoss`).

    Args:
        config: ``"outdoor"``, ``"indoor"`` or ``"indoor_new"`` (see :data:`LOFTR_CONFIGS`).
        coarse_threshold: dual-softmax confidence threshold (kornia keeps ``conf > max(thr, 0)``).
        border_removal: coarse cells removed at each image border (2; 0 for the ScanNet eval).
        weights: optional checkpoint path, loaded with :meth:`load_weights`.

    Call with ``(image0, image1, mask0=None, mask1=None)`` (see :class:`Matcher`): images
    (B, 1, H, W) in [0, 1]; masks (B, H, W) bool, True on valid pixels, the valid region a
    top-left-aligned rectangle (padding right and bottom, kornia's convention).
    """

    name = "loftr"
    tau_schema = ("loftr.coarse_conf", "loftr.coarse_desc_l2", "loftr.coarse_desc_cos",
                  "loftr.fine_std")

    def __init__(
        self,
        config: str = "outdoor",
        coarse_threshold: float = 0.2,
        border_removal: int = 2,
        weights: str | Path | None = None,
    ) -> None:
        nn.Module.__init__(self)
        if config not in LOFTR_CONFIGS:
            raise UsageError(f"config must be one of {LOFTR_CONFIGS}, got {config!r}")
        if int(border_removal) < 0:
            raise UsageError(f"border_removal must be >= 0, got {border_removal}")
        self.config = config
        self.coarse_threshold = float(coarse_threshold)
        self.border_removal = int(border_removal)
        self.weights = None if weights is None else str(weights)
        cfg = copy.deepcopy(default_cfg)
        cfg["match_coarse"]["thr"] = self.coarse_threshold
        cfg["match_coarse"]["border_rm"] = self.border_removal
        cfg["coarse"]["temp_bug_fix"] = config == "indoor_new"
        self.loftr = LoFTR(pretrained=None, config=cfg)
        self.eval()
        if weights is not None:
            self.load_weights(weights)

    def train(self, mode: bool = True) -> LoFTRMatcher:
        """Set ``mode`` on the backbone and transformers; keep kornia's matching heads in eval.

        ``mode`` reaches every learnable sub-module (BatchNorm statistics update in training
        mode). kornia's ``coarse_matching`` and ``fine_matching`` stay in evaluation mode, and
        so does the flag of the kornia ``LoFTR`` container itself: their training branch pads
        the predictions with ground-truth matches and is entered only inside
        :meth:`forward_train`, so :meth:`match_raw` never reaches it (in training mode it
        still differs from evaluation mode through the BatchNorm batch statistics).
        """
        super().train(mode)
        self.loftr.training = False
        self.loftr.coarse_matching.eval()
        self.loftr.fine_matching.eval()
        return self

    @property
    def device(self) -> torch.device:
        """Device of the model parameters."""
        return next(self.loftr.parameters()).device

    def load_weights(self, path: str | Path) -> None:
        """Load an official LoFTR or a kornia-format checkpoint (strict).

        The file is read with ``torch.load(path, map_location="cpu", weights_only=True)``:
        pickles holding anything but tensors and plain containers are refused.

        Args:
            path: checkpoint file, ``{'state_dict': {'matcher.<key>': ...}}`` (official) or a
                kornia ``LoFTR.state_dict()`` (see
                :func:`twoview.models.matchers.loftr_weights.convert_state_dict`).

        Raises:
            FileNotFoundError: when ``path`` is not a file (the message names it).
            ValueError: when the file name names the other model (``indoor`` / ``outdoor``).
            ValueError: when the file is not a weights-only pickle, is not a state dict, or
                its keys (or shapes) do not match the model; the message lists the missing
                and unexpected keys.
        """
        sd = read_state_dict(path, self.config)
        own = self.loftr.state_dict()
        missing = sorted(set(own) - set(sd))
        unexpected = sorted(set(sd) - set(own))
        if missing or unexpected:
            raise UsageError(f"LoFTR checkpoint {str(path)!r} does not match the model: "
                             f"missing keys {missing}, unexpected keys {unexpected}")
        wrong = [f"{k}: {tuple(sd[k].shape)} vs {tuple(v.shape)}" for k, v in own.items()
                 if tuple(sd[k].shape) != tuple(v.shape)]
        if wrong:
            raise UsageError(f"LoFTR checkpoint {str(path)!r}: shape mismatch {wrong}")
        nn.Module.load_state_dict(self.loftr, sd, strict=True)
        self.weights = str(path)

    @torch.no_grad()
    def match_raw(
        self, image0: Tensor, image1: Tensor, mask0: Tensor | None = None,
        mask1: Tensor | None = None,
    ) -> dict[str, Tensor]:
        """Run kornia's LoFTR and collect the matched coarse descriptors and fine std.

        Args:
            image0: (B, 1, H0, W0) float images in [0, 1] (any device; moved to the model's).
            image1: (B, 1, H1, W1) float images in [0, 1].
            mask0: optional (B, H0, W0) bool valid-pixel mask of image0.
            mask1: optional (B, H1, W1) bool valid-pixel mask of image1.

        Returns:
            dict on the model device with ``kpts0``, ``kpts1`` (M, 2), ``batch_idx`` (M,)
            int64, ``conf`` (M,), ``desc0``, ``desc1`` (M, C) matched coarse descriptors
            and ``std`` (M,) fine std.
        """
        dev = self.device
        data: dict[str, Tensor] = {"image0": image0.to(dev), "image1": image1.to(dev)}
        if mask0 is not None or mask1 is not None:
            for side, (img, m) in enumerate(((image0, mask0), (image1, mask1))):
                if m is None:
                    m = torch.ones(img.shape[0], *img.shape[-2:], dtype=torch.bool)
                data[f"mask{side}"] = m.to(dev)
        cache: dict[str, Any] = {}

        def coarse_hook(_mod: nn.Module, args: tuple[Any, ...], _out: Any) -> None:
            cache["feat_c0"], cache["feat_c1"], cache["data"] = args[0], args[1], args[2]

        def fine_hook(_mod: nn.Module, args: tuple[Any, ...], _out: Any) -> None:
            cache["expec_f"] = args[2]["expec_f"]

        handles = [self.loftr.coarse_matching.register_forward_hook(coarse_hook),
                   self.loftr.fine_matching.register_forward_hook(fine_hook)]
        try:
            out = self.loftr(data)
        finally:
            for h in handles:
                h.remove()
        d = cache["data"]
        b_ids, i_ids, j_ids = d["b_ids"], d["i_ids"], d["j_ids"]
        return {
            "kpts0": out["keypoints0"], "kpts1": out["keypoints1"],
            "batch_idx": out["batch_indexes"].long(), "conf": out["confidence"],
            "desc0": cache["feat_c0"][b_ids, i_ids], "desc1": cache["feat_c1"][b_ids, j_ids],
            "std": cache["expec_f"][:, 2],
        }

    def forward_train(self, batch: Mapping[str, Any],
                      supervision: Mapping[str, Any]) -> dict[str, Any]:
        """Differentiable LoFTR forward with ground-truth padding, for training.

        Runs kornia's stages as ``LoFTR.forward`` does (feature extraction, coarse
        transformer, coarse matching, fine preprocessing, fine transformer, fine matching),
        with the ground-truth coarse matches of ``supervision`` in the data dict and the
        matching heads switched to training mode for the call (restored afterwards), so that
        kornia samples the predicted coarse matches and pads them with ground-truth ones
        (``gt_mask``). The backbone and transformers run in the matcher's current mode.
        When kornia's minimum number of pads (``train_pad_num_gt_min``, 200) is not below
        its training budget (``train_coarse_percent`` of the candidate cells), as for small
        images, the minimum is lowered to half the budget for the call.

        Args:
            batch: ``image0`` (B, 1, H0, W0), ``image1`` (B, 1, H1, W1) in [0, 1], optional
                ``mask0`` (B, H0, W0), ``mask1`` (B, H1, W1) bool padding masks (kornia's).
            supervision: :func:`coarse_supervision` of the batch (``spv_*_ids``, ``hw*_c``).

        Returns:
            dict on the model device: ``conf_matrix`` (B, L0, L1) dual-softmax confidences;
            ``b_ids``, ``i_ids``, ``j_ids`` (M,) int64 coarse matches (predicted, then
            ground-truth pads); ``gt_mask`` (M,) bool True on the pads; ``expec_f`` (M, 3)
            ``[dx, dy, std]`` fine expectation in window units; ``kpts0``, ``kpts1`` (M, 2)
            pixels (``kpts1`` differentiable through ``expec_f``); ``conf`` (M,)
            ``conf_matrix[b, i, j]``; ``tau`` (M, 4) float32 side features, defined as in
            :meth:`_match`; ``hw0_c``, ``hw1_c`` (h, w) coarse grid sizes.

        Raises:
            ValueError: on malformed images or when the supervision's grid does not match.
        """
        lo = self.loftr
        dev = self.device
        for key in ("image0", "image1"):
            img = batch.get(key)
            if not isinstance(img, Tensor) or img.ndim != 4 or img.shape[1] != 1:
                shape = tuple(img.shape) if isinstance(img, Tensor) else type(img).__name__
                raise ValueError(f"batch[{key!r}]: expected shape (B, 1, H, W), got {shape}")
        image0, image1 = batch["image0"].to(dev), batch["image1"].to(dev)
        n = image0.shape[0]
        if image1.shape[0] != n:
            raise ValueError(f"batch sizes differ: image0 {n}, image1 {image1.shape[0]}")
        stride_c, stride_f = lo.config["resolution"]
        if image0.shape[2:] == image1.shape[2:]:
            both = lo.extract_features(torch.cat([image0, image1], dim=0))
            feats = [{k: v[:n] for k, v in both.items()}, {k: v[n:] for k, v in both.items()}]
        else:
            feats = [lo.extract_features(image0), lo.extract_features(image1)]
        feat_c0, feat_f0 = feats[0]["coarse"], feats[0]["fine"]
        feat_c1, feat_f1 = feats[1]["coarse"], feats[1]["fine"]
        hw0_c, hw1_c = tuple(feat_c0.shape[2:]), tuple(feat_c1.shape[2:])
        for side, hw in ((0, hw0_c), (1, hw1_c)):
            if tuple(supervision[f"hw{side}_c"]) != hw:
                raise ValueError(f"supervision['hw{side}_c'] = {tuple(supervision[f'hw{side}_c'])}"
                                 f" does not match the coarse grid {hw} of image{side}")
        data: dict[str, Any] = {
            "bs": n, "stride_c": stride_c, "stride_f": stride_f, "hw0_c": feat_c0.shape[2:],
            "hw1_c": feat_c1.shape[2:], "hw0_f": feat_f0.shape[2:], "hw1_f": feat_f1.shape[2:],
        }
        for key in ("spv_b_ids", "spv_i_ids", "spv_j_ids"):
            data[key] = supervision[key].to(dev, torch.int64)
        feat_c0 = feat_c0.permute(0, 2, 3, 1).flatten(1, 2).contiguous()
        feat_c1 = feat_c1.permute(0, 2, 3, 1).flatten(1, 2).contiguous()
        masks_c: list[Tensor | None] = [None, None]
        if batch.get("mask0") is not None or batch.get("mask1") is not None:
            for side, (img, hw) in enumerate(((image0, hw0_c), (image1, hw1_c))):
                m = batch.get(f"mask{side}")
                if m is None:
                    m = torch.ones(n, *img.shape[2:], dtype=torch.bool, device=dev)
                m = m.to(dev)[..., ::stride_c, ::stride_c]
                masks_c[side] = m.flatten(-2)
                data[f"mask{side}"] = m.reshape(n, *hw).bool()
        feat_c0, feat_c1 = lo.loftr_coarse(feat_c0, feat_c1, masks_c[0], masks_c[1])

        cm, fm = lo.coarse_matching, lo.fine_matching
        saved = (cm.training, fm.training, cm.train_pad_num_gt_min)
        if "mask0" in data:
            candidates = int(compute_max_candidates(data["mask0"], data["mask1"]))
        else:
            candidates = n * max(feat_c0.shape[1], feat_c1.shape[1])
        budget = int(candidates * cm.train_coarse_percent)
        if budget < 1:
            raise ValueError(f"images too small for LoFTR training: {candidates} candidates")
        try:
            cm.train()
            fm.train()
            if cm.train_pad_num_gt_min >= budget:
                cm.train_pad_num_gt_min = budget // 2
            cm(feat_c0, feat_c1, data, mask_c0=masks_c[0], mask_c1=masks_c[1])
            ff0, ff1 = lo.fine_preprocess(feat_f0, feat_f1, feat_c0, feat_c1, data)
            if ff0.shape[0] != 0:
                ff0, ff1 = lo.loftr_fine(ff0, ff1)
            fm(ff0, ff1, data)
        finally:
            cm.train(saved[0])
            fm.train(saved[1])
            cm.train_pad_num_gt_min = saved[2]

        b_ids, i_ids, j_ids = data["b_ids"], data["i_ids"], data["j_ids"]
        expec_f = data["expec_f"]
        conf = data["conf_matrix"][b_ids, i_ids, j_ids]
        w0, w1 = hw0_c[1], hw1_c[1]
        cell0 = torch.stack([i_ids % w0, i_ids // w0], dim=1).to(expec_f.dtype)
        cell1 = torch.stack([j_ids % w1, j_ids // w1], dim=1).to(expec_f.dtype)
        radius = data["W"] // 2
        kpts1 = cell1 * stride_c + expec_f[:, :2] * (radius * stride_f)
        return {
            "conf_matrix": data["conf_matrix"], "b_ids": b_ids, "i_ids": i_ids, "j_ids": j_ids,
            "gt_mask": data["gt_mask"], "expec_f": expec_f, "kpts0": cell0 * stride_c,
            "kpts1": kpts1, "conf": conf,
            "tau": _side_features(conf, feat_c0[b_ids, i_ids], feat_c1[b_ids, j_ids],
                                  expec_f[:, 2]),
            "hw0_c": hw0_c, "hw1_c": hw1_c,
        }

    def _match(
        self, image0: Tensor, image1: Tensor, mask0: Tensor | None, mask1: Tensor | None
    ) -> Matches:
        raw = self.match_raw(image0, image1, mask0, mask1)
        tau = _side_features(raw["conf"], raw["desc0"], raw["desc1"], raw["std"])
        cpu = torch.device("cpu")
        return Matches(
            kpts0=raw["kpts0"].to(cpu, torch.float32),
            kpts1=raw["kpts1"].to(cpu, torch.float32),
            batch_idx=raw["batch_idx"].to(cpu),
            tau=tau.to(cpu),
            batch_size=int(image0.shape[0]),
            tau_schema=self.tau_schema,
        )

    def __repr__(self) -> str:
        return (f"{type(self).__name__}(config={self.config!r}, "
                f"coarse_threshold={self.coarse_threshold!r}, "
                f"border_removal={self.border_removal!r}, weights={self.weights!r})")
