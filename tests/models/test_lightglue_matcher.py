"""LightGlueMatcher: the Matches contract, tau, configs, and the Motorcycle pair."""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
import pytest
import skimage.data
import torch
from hydra.utils import instantiate
from omegaconf import OmegaConf

from twoview.demo import motorcycle_pair
from twoview.estimators import build
from twoview.geometry import relative_pose_error
from twoview.models.matchers import LightGlueMatcher, Matches
from twoview.models.matchers.lightglue import tau_schema
from twoview.models.matchers.pretrained import INSTALL, WEIGHTS, weights_dir

try:
    HAVE_WEIGHTS = all((weights_dir() / name).is_file() for name in WEIGHTS)
except FileNotFoundError:
    HAVE_WEIGHTS = False
pytestmark = pytest.mark.skipif(not HAVE_WEIGHTS, reason=f"weights missing: {INSTALL}")

CONF = Path(__file__).resolve().parents[2] / "conf" / "matcher"


@pytest.fixture(scope="module")
def small_pair() -> tuple[np.ndarray, np.ndarray]:
    """The Motorcycle pair at a quarter of its size (125 x 185), grayscale uint8."""
    left, right, _ = skimage.data.stereo_motorcycle()
    return tuple(cv2.resize(cv2.cvtColor(im, cv2.COLOR_RGB2GRAY), (185, 125),
                            interpolation=cv2.INTER_AREA) for im in (left, right))


@pytest.fixture(scope="module")
def aliked() -> LightGlueMatcher:
    return LightGlueMatcher("aliked", max_keypoints=256)


def test_contract_and_tau(aliked: LightGlueMatcher, small_pair) -> None:
    im0, im1 = small_pair
    m = aliked(im0, im1)
    assert isinstance(m, Matches) and m.batch_size == 1 and len(m) > 50
    assert m.tau_schema == tau_schema("aliked") == aliked.tau_schema
    assert m.kpts0.dtype == m.tau.dtype == torch.float32 and m.tau.shape == (len(m), 4)
    h, w = im0.shape
    for k in (m.kpts0, m.kpts1):
        assert bool(((k >= 0) & (k <= torch.tensor([w - 1, h - 1]))).all())
    conf, s0, s1, dist = m.tau.unbind(-1)
    assert bool(((conf > 0.1) & (conf <= 1)).all())  # LightGlue's filter_threshold
    assert bool(((s0 >= 0) & (s0 <= 1) & (s1 >= 0) & (s1 <= 1)).all())
    assert bool(((dist >= 0) & (dist <= 2)).all()) and float(dist.std()) > 0
    # rectified pair: matches sit on (nearly) the same row
    assert float((m.kpts0[:, 1] - m.kpts1[:, 1]).abs().median()) < 1.0
    # deterministic, and the same pair as a batch gives the same matches per pair
    again = aliked(torch.from_numpy(np.stack([im0, im0]))[:, None].float() / 255,
                   torch.from_numpy(np.stack([im1, im1]))[:, None].float() / 255)
    assert again.batch_size == 2 and again.tau_schema == m.tau_schema
    for b in range(2):
        p = again.pair(b)
        assert torch.allclose(p.kpts0, m.kpts0) and torch.allclose(p.tau, m.tau, atol=1e-5)
    assert not aliked.training


def test_colour_mask_and_resize(aliked: LightGlueMatcher, small_pair) -> None:
    im0, im1 = small_pair
    rgb0, rgb1 = (np.repeat(im[..., None], 3, axis=2) for im in (im0, im1))
    grey, colour = aliked(im0, im1), aliked(rgb0, rgb1)
    assert torch.allclose(grey.kpts0, colour.kpts0) and len(grey) == len(colour)
    mask = np.zeros(im0.shape, dtype=bool)
    mask[:, : im0.shape[1] // 2] = True
    half = aliked(im0, im1, mask0=mask)
    assert 0 < len(half) < len(grey) and bool((half.kpts0[:, 0] < im0.shape[1] // 2 + 1).all())
    big = cv2.resize(im0, None, fx=2, fy=2), cv2.resize(im1, None, fx=2, fy=2)
    resized = LightGlueMatcher("aliked", max_keypoints=256, image_size=185)
    out = resized(*big)
    assert len(out) > 50 and float(out.kpts0[:, 0].max()) > 185  # pixels of the given images
    with pytest.raises(ValueError, match="features"):
        LightGlueMatcher("superpoint")
    with pytest.raises(ValueError, match="max_keypoints"):
        LightGlueMatcher("aliked", max_keypoints=0)


def test_disk_small_pair(small_pair) -> None:
    im0, im1 = small_pair
    m = LightGlueMatcher("disk", max_keypoints=256)(im0, im1)
    assert len(m) > 30 and m.tau_schema == tau_schema("disk") != tau_schema("aliked")
    assert float((m.kpts0 - m.kpts0.round()).abs().max()) == 0.0  # DISK: integer pixels


@pytest.mark.parametrize(("name", "features"), [("aliked_lightglue", "aliked"),
                                                ("disk_lightglue", "disk")])
def test_configs_build_the_matcher(name: str, features: str) -> None:
    cfg = OmegaConf.load(CONF / f"{name}.yaml")
    assert cfg.max_keypoints == 2048 and "detection_threshold" in cfg and "image_size" in cfg
    m = instantiate(cfg)
    assert isinstance(m, LightGlueMatcher) and m.features == features
    assert m.max_keypoints == 2048 and not m.training


@pytest.mark.slow
def test_motorcycle_aliked_magsac_px() -> None:
    left, right, K0, K1 = motorcycle_pair(colour=True)  # the networks were trained on colour
    m = LightGlueMatcher("aliked")(left, right)
    assert len(m) >= 1000
    res = build("magsac_px")(m.kpts0, m.kpts1, K0, K1)
    assert res.success
    f64 = torch.float64
    err_R, err_t = relative_pose_error(
        torch.as_tensor(res.R, dtype=f64)[None], torch.as_tensor(res.t, dtype=f64)[None],
        torch.eye(3, dtype=f64)[None], torch.tensor([[-1.0, 0.0, 0.0]], dtype=f64))
    assert float(err_R[0]) <= 0.5 and float(err_t[0]) <= 0.5


def test_an_image_seen_again_is_not_detected_again(small_pair, monkeypatch) -> None:
    im0, im1 = small_pair
    matcher = LightGlueMatcher("aliked", max_keypoints=256)
    fresh = matcher(im0, im1)
    calls = []
    run = matcher._run_detector
    monkeypatch.setattr(matcher, "_run_detector", lambda *a: calls.append(1) or run(*a))
    again = matcher(im0, im1)
    assert not calls  # both images come from the detection cache
    for a, b in ((fresh.kpts0, again.kpts0), (fresh.kpts1, again.kpts1), (fresh.tau, again.tau)):
        assert torch.equal(a, b)
    matcher(im0, np.ascontiguousarray(im1[:, ::-1]))  # another image is detected
    assert len(calls) == 1
    mask = np.ones_like(im0, dtype=bool)
    mask[:, :60] = False
    masked = matcher(im0, im1, mask0=mask)  # the mask is part of the key
    assert len(calls) == 2 and bool((masked.kpts0[:, 0] >= 59).all())
