"""SIFT (OpenCV) with Lowe's ratio test and an optional mutual nearest-neighbour check.

Side features ``tau`` per match (the shared 4-channel layout ``[conf, d_2, d_cos, std]``):

0. ``1 - ratio``, with ratio = d(best) / d(second best) in image 1 (larger is better);
1. L2 distance of the two unit-normalised descriptors, in [0, 2];
2. cosine distance ``1 - cos`` of the descriptors (for unit descriptors this equals
   ``d_2**2 / 2``: kept as its own channel for the contract, where LoFTR's differs);
3. keypoint scale, the geometric mean of the two OpenCV keypoint diameters, in pixels.

Schema (:attr:`SIFTMatcher.tau_schema`): ``sift.one_minus_ratio``, ``sift.desc_l2``,
``sift.desc_cos``, ``sift.scale_px``.

Determinism: keypoints are sorted by (response descending, x, y, size, angle) before they
are capped at ``max_keypoints``, so the order does not depend on OpenCV's threading, and
the matches of a pair come in the order of their image-0 keypoint (NOTES: OpenCV's
RANSAC depends on the match order).

Example:
    >>> m = SIFTMatcher(max_keypoints=2048)(gray0_uint8, gray1_uint8)
    >>> m.kpts0.shape, m.tau.shape
    (torch.Size([713, 2]), torch.Size([713, 4]))
"""

from __future__ import annotations

from typing import NamedTuple

import cv2
import numpy as np
import torch
from torch import Tensor

from twoview.errors import UsageError
from twoview.models.matchers.base import TAU_CHANNELS, Matcher, Matches

__all__ = ["Keypoints", "SIFTMatcher"]


class Keypoints(NamedTuple):
    """SIFT keypoints of one image.

    Attributes:
        xy: (K, 2) float64 pixel coordinates ``(u, v)``.
        size: (K,) float64 OpenCV keypoint diameters in pixels.
        desc: (K, 128) float32 unit-L2 descriptors.
    """

    xy: np.ndarray
    size: np.ndarray
    desc: np.ndarray


def _to_uint8(image: Tensor) -> np.ndarray:
    """(H, W) float tensor in [0, 1] -> uint8 array (exact for images that came from uint8)."""
    return np.ascontiguousarray((image.clamp(0, 1) * 255.0).round().to(torch.uint8).numpy())


def _empty_keypoints() -> Keypoints:
    return Keypoints(np.zeros((0, 2)), np.zeros(0), np.zeros((0, 128), np.float32))


class SIFTMatcher(Matcher):
    """OpenCV SIFT + nearest-neighbour matching with Lowe's ratio test.

    Args:
        max_keypoints: keypoints kept per image, strongest response first (None: all).
        ratio: Lowe's ratio threshold; a match needs d(best) / d(second) < ratio.
        mutual: keep only mutual nearest neighbours.
        n_octave_layers: ``cv2.SIFT_create`` nOctaveLayers (OpenCV default 3).
        contrast_threshold: ``cv2.SIFT_create`` contrastThreshold (default 0.04).
        edge_threshold: ``cv2.SIFT_create`` edgeThreshold (default 10).
        sigma: ``cv2.SIFT_create`` sigma (default 1.6).

    Call with ``(image0, image1, mask0=None, mask1=None)`` (see :class:`Matcher`); a mask
    restricts detection to its bounding box and its True pixels, so a zero-padded image
    gives the keypoints of the unpadded one.
    """

    name = "sift"
    tau_schema = ("sift.one_minus_ratio", "sift.desc_l2", "sift.desc_cos", "sift.scale_px")

    def __init__(
        self,
        max_keypoints: int | None = 4096,
        ratio: float = 0.8,
        mutual: bool = True,
        n_octave_layers: int = 3,
        contrast_threshold: float = 0.04,
        edge_threshold: float = 10.0,
        sigma: float = 1.6,
    ) -> None:
        if max_keypoints is not None and int(max_keypoints) < 1:
            raise UsageError(f"max_keypoints must be >= 1 or None, got {max_keypoints}")
        if not 0.0 < float(ratio) <= 1.0:
            raise UsageError(f"ratio must lie in (0, 1], got {ratio}")
        self.max_keypoints = None if max_keypoints is None else int(max_keypoints)
        self.ratio = float(ratio)
        self.mutual = bool(mutual)
        self.n_octave_layers = int(n_octave_layers)
        self.contrast_threshold = float(contrast_threshold)
        self.edge_threshold = float(edge_threshold)
        self.sigma = float(sigma)

    def _sift(self) -> cv2.SIFT:
        return cv2.SIFT_create(
            nfeatures=self.max_keypoints or 0, nOctaveLayers=self.n_octave_layers,
            contrastThreshold=self.contrast_threshold, edgeThreshold=self.edge_threshold,
            sigma=self.sigma,
        )

    def detect(self, image: np.ndarray, mask: np.ndarray | None = None) -> Keypoints:
        """Detect and describe SIFT keypoints of one image.

        Args:
            image: (H, W) uint8 grayscale.
            mask: optional (H, W) bool; detection runs on its bounding box, at True pixels.

        Returns:
            Keypoints in a deterministic order, at most ``max_keypoints``.
        """
        x_off = y_off = 0
        cv_mask = None
        if mask is not None:
            rows, cols = np.flatnonzero(mask.any(1)), np.flatnonzero(mask.any(0))
            if rows.size == 0:
                return _empty_keypoints()
            y_off, x_off = int(rows[0]), int(cols[0])
            sl = (slice(y_off, int(rows[-1]) + 1), slice(x_off, int(cols[-1]) + 1))
            image, mask = image[sl], mask[sl]
            cv_mask = None if mask.all() else mask.astype(np.uint8) * 255
        kps, desc = self._sift().detectAndCompute(np.ascontiguousarray(image), cv_mask)
        if desc is None or len(kps) == 0:
            return _empty_keypoints()
        attrs = np.array([(k.pt[0], k.pt[1], k.size, k.angle, k.response) for k in kps],
                         dtype=np.float64)
        order = np.lexsort((attrs[:, 3], attrs[:, 2], attrs[:, 1], attrs[:, 0], -attrs[:, 4]))
        if self.max_keypoints is not None:
            order = order[: self.max_keypoints]
        desc = desc[order].astype(np.float32)
        desc /= np.maximum(np.linalg.norm(desc, axis=1, keepdims=True), 1e-12)
        xy = attrs[order, :2] + np.array([x_off, y_off], dtype=np.float64)
        return Keypoints(xy, attrs[order, 2], desc)

    def match_descriptors(
        self, desc0: np.ndarray, desc1: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """Ratio-test (and mutual) nearest-neighbour matching of unit descriptors.

        Args:
            desc0: (K0, D) unit-L2 descriptors of image 0.
            desc1: (K1, D) unit-L2 descriptors of image 1.

        Returns:
            idx0, idx1: (M,) int64 matched keypoint indices, ``idx0`` increasing;
            ratio: (M,) float64 d(best) / d(second best); cos: (M,) float64 cosine similarity.
        """
        empty = np.zeros(0, np.int64), np.zeros(0, np.int64), np.zeros(0), np.zeros(0)
        if desc0.shape[0] == 0 or desc1.shape[0] < 2:
            return empty
        sim = torch.from_numpy(desc0) @ torch.from_numpy(desc1).T
        top, nn01 = torch.topk(sim, 2, dim=1)
        top = top.double().clamp(-1.0, 1.0)
        dist = torch.sqrt((2.0 - 2.0 * top).clamp_min(0.0))
        ratio = torch.where(dist[:, 1] > 0, dist[:, 0] / dist[:, 1].clamp_min(1e-300),
                            torch.ones_like(dist[:, 0]))
        keep = ratio < self.ratio
        idx1 = nn01[:, 0]
        if self.mutual:
            nn10 = torch.argmax(sim, dim=0)
            keep &= nn10[idx1] == torch.arange(desc0.shape[0])
        idx0 = torch.nonzero(keep).ravel()
        return (idx0.numpy(), idx1[idx0].numpy(), ratio[idx0].numpy(),
                top[idx0, 0].numpy())

    def match_pair(
        self, image0: np.ndarray, image1: np.ndarray,
        mask0: np.ndarray | None = None, mask1: np.ndarray | None = None,
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Match one pair of uint8 images.

        Returns:
            kpts0, kpts1: (M, 2) float64 pixels; tau: (M, 4) float64 (see module docstring).
        """
        k0 = self.detect(image0, mask0)
        k1 = self.detect(image1, mask1)
        i0, i1, ratio, cos = self.match_descriptors(k0.desc, k1.desc)
        tau = np.empty((i0.size, TAU_CHANNELS))
        tau[:, 0] = 1.0 - ratio
        tau[:, 1] = np.sqrt(np.clip(2.0 - 2.0 * cos, 0.0, None))
        tau[:, 2] = 1.0 - cos
        tau[:, 3] = np.sqrt(k0.size[i0] * k1.size[i1])
        return k0.xy[i0], k1.xy[i1], tau

    def _match(
        self, image0: Tensor, image1: Tensor, mask0: Tensor | None, mask1: Tensor | None
    ) -> Matches:
        parts0, parts1, taus, bidx = [], [], [], []
        for b in range(image0.shape[0]):
            m0 = None if mask0 is None else mask0[b].numpy()
            m1 = None if mask1 is None else mask1[b].numpy()
            x0, x1, tau = self.match_pair(_to_uint8(image0[b, 0]), _to_uint8(image1[b, 0]),
                                          m0, m1)
            parts0.append(x0)
            parts1.append(x1)
            taus.append(tau)
            bidx.append(np.full(x0.shape[0], b, dtype=np.int64))
        f32 = torch.float32
        return Matches(
            kpts0=torch.as_tensor(np.concatenate(parts0), dtype=f32),
            kpts1=torch.as_tensor(np.concatenate(parts1), dtype=f32),
            batch_idx=torch.from_numpy(np.concatenate(bidx)),
            tau=torch.as_tensor(np.concatenate(taus), dtype=f32),
            batch_size=int(image0.shape[0]),
            tau_schema=self.tau_schema,
        )
