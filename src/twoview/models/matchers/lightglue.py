"""Pretrained ALIKED + LightGlue and DISK + LightGlue (kornia's modules) as a :class:`Matcher`.

The networks are kornia's ``ALIKED``, ``DISK`` and ``LightGlue``, built without weights and
loaded from the pinned files of :mod:`twoview.models.matchers.pretrained` (no download,
sha256 checked). The models stay in evaluation mode and match under ``torch.no_grad``.

Side features ``tau`` per match (4 channels, schema ``<features>_lightglue.*``):

0. ``confidence``: LightGlue's matching score of the pair, in (0, 1] (its
   ``matching_scores0``; LightGlue keeps matches above ``filter_threshold``);
1. ``score0``: detection score of the keypoint in image 0 (ALIKED: the score map read at the
   keypoint, in [0, 1]; DISK: the raw heatmap logit at the keypoint);
2. ``score1``: the same for the keypoint in image 1;
3. ``desc_l2``: L2 distance of the two unit-normalised descriptors, in [0, 2].

Coordinates: sub-pixel (ALIKED) or integer (DISK) pixel ``(u, v)`` of the given images;
with ``image_size`` the images are resized (longer side) for detection and the keypoints
scaled back. A pair's matches come in the order of their image-0 keypoint.

Example:
    >>> m = LightGlueMatcher("aliked", max_keypoints=2048)(gray0_uint8, gray1_uint8)
    >>> m.tau.shape, m.tau_schema[0]
    (torch.Size([M, 4]), 'aliked_lightglue.confidence')
"""

from __future__ import annotations

import hashlib
import re
from collections import OrderedDict
from typing import Any

import kornia.feature as KF
import numpy as np
import torch
import torch.nn.functional as F
from torch import Tensor, nn

from twoview.errors import UsageError
from twoview.models.matchers.base import Matcher, Matches, _as_mask_batch, as_image_batch
from twoview.models.matchers.pretrained import load_weights

__all__ = ["FEATURES", "LightGlueMatcher", "lightglue_state_dict", "tau_schema"]

FEATURES = ("aliked", "disk")
"""Supported local features (each with its pinned detector and LightGlue weights)."""

LIGHTGLUE_FILES = {"aliked": "aliked_lightglue.pth", "disk": "disk_lightglue.pth"}
DERIVED_KEYS = frozenset({"confidence_thresholds"})
"""LightGlue buffers absent from the files: the constructor computes them."""

_OLD_LAYER = re.compile(r"^(self_attn|cross_attn)\.(\d+)\.")

DETECTION_CACHE_SIZE = 256
"""Images whose detections a matcher keeps: a benchmark that pairs one image with many others
(KITTI's (i, i + gap) pairs) detects each image once, since detection costs far more than
LightGlue itself on a CPU. At 2048 keypoints an entry is about 1 MB."""


def tau_schema(features: str) -> tuple[str, str, str, str]:
    """Channel names of the LightGlue side features of ``features`` (module docstring)."""
    prefix = f"{features}_lightglue"
    return (f"{prefix}.confidence", f"{prefix}.score0", f"{prefix}.score1",
            f"{prefix}.desc_l2")


def lightglue_state_dict(features: str) -> tuple[dict[str, Tensor], list[str]]:
    """The pinned LightGlue weights of ``features`` in kornia's key layout.

    The DISK file uses the old names ``self_attn.i.*`` / ``cross_attn.i.*``, renamed to
    ``transformers.i.self_attn.*`` / ``transformers.i.cross_attn.*``; its ``log_assignment.i.r``
    entries have no counterpart in the model and are returned as unused.

    Returns:
        (state dict to load, sorted names of the file's entries the model does not use).
    """
    raw = load_weights(LIGHTGLUE_FILES[features])
    state = {_OLD_LAYER.sub(r"transformers.\2.\1.", k): v for k, v in raw.items()}
    unused = sorted(k for k in state if re.fullmatch(r"log_assignment\.\d+\.r", k))
    return {k: v for k, v in state.items() if k not in unused}, unused


def _is_colour(image: Any) -> bool:
    shape = tuple(getattr(image, "shape", ()))
    return (len(shape) == 3 and shape[-1] == 3) or (len(shape) == 4 and shape[1] == 3)


def _colour_batch(image: Any, name: str) -> Tensor:
    """(H, W, 3) or (B, 3, H, W) colour image, or grayscale -> (B, C, H, W) float in [0, 1]."""
    if not _is_colour(image):
        return as_image_batch(image, name)
    t = torch.as_tensor(np.ascontiguousarray(image) if isinstance(image, np.ndarray) else image)
    if t.dim() == 3:
        t = t.permute(2, 0, 1)[None]
    if t.dtype == torch.uint8:
        return t.to(torch.float32) / 255.0
    if not t.is_floating_point() or (t.numel() and float(t.max()) > 1.0 + 1e-6):
        raise ValueError(f"{name}: colour images must be uint8 or float in [0, 1]")
    return t.detach().to("cpu", torch.float32)


def _build_lightglue(features: str, filter_threshold: float, depth_confidence: float,
                     width_confidence: float) -> KF.LightGlue:
    model = KF.LightGlue(features=None, input_dim=128, filter_threshold=filter_threshold,
                         depth_confidence=depth_confidence, width_confidence=width_confidence)
    state, _ = lightglue_state_dict(features)
    result = model.load_state_dict(state, strict=False)
    if set(result.missing_keys) != DERIVED_KEYS or result.unexpected_keys:
        raise UsageError(f"{LIGHTGLUE_FILES[features]}: keys do not match kornia's LightGlue "
                         f"(missing {result.missing_keys}, unexpected {result.unexpected_keys})")
    return model.eval()


def _build_detector(features: str, max_keypoints: int, detection_threshold: float) -> nn.Module:
    if features == "aliked":
        model: nn.Module = KF.ALIKED("aliked-n16", max_num_keypoints=max_keypoints,
                                     detection_threshold=detection_threshold)
        model.load_state_dict(load_weights("aliked-n16.pth"), strict=True)
    else:
        model = KF.DISK()
        model.load_state_dict(load_weights("disk-depth-save.pth")["extractor"], strict=True)
    return model.eval()


class LightGlueMatcher(Matcher, nn.Module):
    """Pretrained ALIKED or DISK keypoints matched by the pretrained LightGlue.

    Args:
        features: ``"aliked"`` (ALIKED-N16) or ``"disk"`` (DISK, depth checkpoint).
        max_keypoints: keypoint budget per image (ALIKED caps its maxima, DISK keeps the
            strongest).
        detection_threshold: ALIKED: score a maximum must exceed (<= 0: top-k mode);
            DISK: heatmap logit a detection must exceed.
        image_size: detect at this longer side in pixels (images resized, bilinear with
            antialiasing; keypoints returned in the given images' pixels); None: as given.
        filter_threshold: LightGlue's match-score threshold.
        depth_confidence: LightGlue's early-stopping confidence (-1: off).
        width_confidence: LightGlue's point-pruning confidence (-1: off).

    Call with ``(image0, image1, mask0=None, mask1=None)`` (see :class:`Matcher`), or with
    colour images, (H, W, 3) uint8 arrays or (B, 3, H, W) float tensors in [0, 1] (the
    networks were trained on colour; grayscale is repeated to three channels). Keypoints
    outside a mask are dropped before matching. Pairs of a batch are matched one at a time.

    Raises:
        FileNotFoundError, ValueError: weights missing or not the pinned files (see
            :func:`twoview.models.matchers.pretrained.load_weights`).
    """

    name = "lightglue"

    def __init__(
        self,
        features: str = "aliked",
        max_keypoints: int = 2048,
        detection_threshold: float = 0.0,
        image_size: int | None = None,
        filter_threshold: float = 0.1,
        depth_confidence: float = 0.95,
        width_confidence: float = 0.99,
    ) -> None:
        nn.Module.__init__(self)
        if features not in FEATURES:
            raise UsageError(f"features must be one of {FEATURES}, got {features!r}")
        if int(max_keypoints) < 1:
            raise UsageError(f"max_keypoints must be >= 1, got {max_keypoints}")
        if image_size is not None and int(image_size) < 32:
            raise UsageError(f"image_size must be >= 32 or None, got {image_size}")
        self.features = features
        self.max_keypoints = int(max_keypoints)
        self.detection_threshold = float(detection_threshold)
        self.image_size = None if image_size is None else int(image_size)
        self.filter_threshold = float(filter_threshold)
        self.depth_confidence = float(depth_confidence)
        self.width_confidence = float(width_confidence)
        self.tau_schema = tau_schema(features)
        self.detector = _build_detector(features, self.max_keypoints, self.detection_threshold)
        self.lightglue = _build_lightglue(features, self.filter_threshold,
                                          self.depth_confidence, self.width_confidence)
        self._detections: OrderedDict[str, tuple[Tensor, Tensor, Tensor]] = OrderedDict()
        self.eval()

    def __call__(self, image0: Any, image1: Any, mask0: Any = None, mask1: Any = None
                 ) -> Matches:
        """Match image0 against image1; also takes colour images (class docstring)."""
        if not (_is_colour(image0) or _is_colour(image1)):
            return Matcher.__call__(self, image0, image1, mask0, mask1)
        im0, im1 = _colour_batch(image0, "image0"), _colour_batch(image1, "image1")
        if im0.shape[0] != im1.shape[0]:
            raise ValueError(f"batch sizes differ: {im0.shape[0]} vs {im1.shape[0]}")
        return self._match(im0, im1, _as_mask_batch(mask0, im0, "mask0"),
                           _as_mask_batch(mask1, im1, "mask1"))

    def _detect(self, image: Tensor, mask: Tensor | None) -> tuple[Tensor, Tensor, Tensor]:
        """(K, 2) pixels, (K,) scores, (K, D) unit descriptors of one (1, C, H, W) image.

        Detections are kept for the last :data:`DETECTION_CACHE_SIZE` images, keyed by the
        image's and the mask's bytes, so an image matched again is not detected again.
        """
        digest = hashlib.sha1()
        for t in (image, mask):
            if t is not None:
                digest.update(f"{t.dtype}{tuple(t.shape)}{t.device}".encode())
                digest.update(t.detach().contiguous().cpu().numpy().tobytes())
        key = digest.hexdigest()
        if key in self._detections:
            self._detections.move_to_end(key)
            return self._detections[key]
        found = self._run_detector(image, mask)
        self._detections[key] = found
        if len(self._detections) > DETECTION_CACHE_SIZE:
            self._detections.popitem(last=False)
        return found

    def _run_detector(self, image: Tensor, mask: Tensor | None
                      ) -> tuple[Tensor, Tensor, Tensor]:
        h, w = image.shape[-2:]
        scale = 1.0
        if self.image_size is not None and max(h, w) != self.image_size:
            scale = self.image_size / max(h, w)
            size = (max(round(h * scale), 1), max(round(w * scale), 1))
            image = F.interpolate(image, size=size, mode="bilinear", align_corners=False,
                                  antialias=True)
        rgb = image.expand(-1, 3, -1, -1)
        if self.features == "aliked":
            feats = self.detector(rgb)[0]
            xy, score = feats.keypoints, feats.keypoint_scores
        else:
            feats = self.detector(rgb, n=self.max_keypoints,
                                  score_threshold=self.detection_threshold,
                                  pad_if_not_divisible=True)[0]
            xy, score = feats.keypoints.to(image.dtype), feats.detection_scores
        desc = feats.descriptors
        if scale != 1.0:  # pixel centres: u_given = (u_resized + 0.5) / scale - 0.5
            xy = (xy + 0.5) * xy.new_tensor([w / image.shape[-1], h / image.shape[-2]]) - 0.5
        if mask is not None:
            u = xy[:, 0].round().long().clamp(0, w - 1)
            v = xy[:, 1].round().long().clamp(0, h - 1)
            keep = mask[v, u]
            xy, score, desc = xy[keep], score[keep], desc[keep]
        return xy, score, desc

    @torch.no_grad()
    def match_pair(
        self, image0: Tensor, image1: Tensor, mask0: Tensor | None = None,
        mask1: Tensor | None = None,
    ) -> tuple[Tensor, Tensor, Tensor]:
        """Match one pair of (1, 1, H, W) float images in [0, 1].

        Returns:
            kpts0, kpts1: (M, 2) float32 pixels; tau: (M, 4) float32 (module docstring).
        """
        k0, s0, d0 = self._detect(image0, mask0)
        k1, s1, d1 = self._detect(image1, mask1)
        empty = k0.new_zeros(0, 2), k0.new_zeros(0, 2), k0.new_zeros(0, 4)
        if k0.shape[0] == 0 or k1.shape[0] == 0:
            return empty
        hw = [(im.shape[-1], im.shape[-2]) for im in (image0, image1)]
        out = self.lightglue({
            f"image{i}": {"keypoints": k[None], "descriptors": d[None],
                          "image_size": k0.new_tensor([hw[i]])}
            for i, (k, d) in enumerate(((k0, d0), (k1, d1)))
        })
        idx1 = out["matches0"][0]
        idx0 = torch.nonzero(idx1 >= 0).ravel()
        idx1 = idx1[idx0]
        tau = torch.stack([out["matching_scores0"][0, idx0], s0[idx0], s1[idx1],
                           (d0[idx0] - d1[idx1]).norm(dim=-1)], dim=-1)
        return k0[idx0].float(), k1[idx1].float(), tau.float()

    def _match(
        self, image0: Tensor, image1: Tensor, mask0: Tensor | None, mask1: Tensor | None
    ) -> Matches:
        dev = next(self.lightglue.parameters()).device
        parts = []
        for b in range(image0.shape[0]):
            parts.append(self.match_pair(
                image0[b:b + 1].to(dev), image1[b:b + 1].to(dev),
                None if mask0 is None else mask0[b].to(dev),
                None if mask1 is None else mask1[b].to(dev)))
        cpu = torch.device("cpu")
        return Matches(
            kpts0=torch.cat([p[0] for p in parts]).to(cpu),
            kpts1=torch.cat([p[1] for p in parts]).to(cpu),
            batch_idx=torch.cat([torch.full((p[0].shape[0],), b, dtype=torch.int64)
                                 for b, p in enumerate(parts)]),
            tau=torch.cat([p[2] for p in parts]).to(cpu),
            batch_size=int(image0.shape[0]),
            tau_schema=self.tau_schema,
        )

    def __repr__(self) -> str:
        return (f"{type(self).__name__}(features={self.features!r}, "
                f"max_keypoints={self.max_keypoints}, "
                f"detection_threshold={self.detection_threshold!r}, "
                f"image_size={self.image_size!r}, filter_threshold={self.filter_threshold!r}, "
                f"depth_confidence={self.depth_confidence!r}, "
                f"width_confidence={self.width_confidence!r})")
