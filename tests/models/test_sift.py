"""SIFTMatcher and the matcher output contract (Matches, pad_matches)."""

from __future__ import annotations

import cv2
import numpy as np
import pytest
import skimage.data
import torch

from twoview.models.matchers import TAU_CHANNELS, Matches, SIFTMatcher, pad_matches

SHIFT = (7.0, 4.0)  # (du, dv) of image 1 relative to image 0


@pytest.fixture(scope="module")
def pair() -> tuple[np.ndarray, np.ndarray]:
    """Two crops of skimage's camera image, image 1 = image 0 moved by SHIFT pixels."""
    cam = cv2.resize(skimage.data.camera(), (256, 256), interpolation=cv2.INTER_AREA)
    du, dv = int(SHIFT[0]), int(SHIFT[1])
    im0 = cam[20:220, 20:220]
    im1 = cam[20 - dv:220 - dv, 20 - du:220 - du]
    return np.ascontiguousarray(im0), np.ascontiguousarray(im1)


@pytest.fixture(scope="module")
def matches(pair: tuple[np.ndarray, np.ndarray]) -> Matches:
    return SIFTMatcher(max_keypoints=1024)(*pair)


def test_contract_shapes_and_tau(matches: Matches) -> None:
    m = len(matches)
    assert m >= 50
    assert matches.kpts0.shape == (m, 2) and matches.kpts1.shape == (m, 2)
    assert matches.tau.shape == (m, TAU_CHANNELS) and matches.batch_idx.shape == (m,)
    assert matches.kpts0.dtype == torch.float32 and matches.batch_idx.dtype == torch.int64
    assert matches.batch_size == 1 and bool((matches.batch_idx == 0).all())
    conf, d2, dcos, scale = matches.tau.double().unbind(-1)
    assert bool(((conf > 1 - 0.8) & (conf <= 1)).all())  # 1 - ratio, ratio < 0.8
    assert bool(((d2 >= 0) & (d2 <= 2)).all())
    torch.testing.assert_close(dcos, d2**2 / 2, atol=1e-5, rtol=0)  # unit descriptors
    assert bool((scale > 0).all())


def test_matches_follow_the_known_shift(matches: Matches) -> None:
    d = matches.kpts1 - matches.kpts0 - torch.tensor(SHIFT)
    assert float((d.norm(dim=1) < 1.0).float().mean()) > 0.9


def test_input_forms_agree_and_batch(pair: tuple[np.ndarray, np.ndarray]) -> None:
    sift = SIFTMatcher(max_keypoints=512)
    ref = sift(*pair)
    as_float = sift(pair[0].astype(np.float32) / 255, pair[1].astype(np.float64) / 255)
    torch.testing.assert_close(as_float.kpts0, ref.kpts0)
    torch.testing.assert_close(as_float.tau, ref.tau)
    batch0 = torch.from_numpy(np.stack([pair[0], pair[1]]))[:, None].float() / 255
    batch1 = torch.from_numpy(np.stack([pair[1], pair[0]]))[:, None].float() / 255
    both = sift(batch0, batch1)
    assert both.batch_size == 2
    assert bool((both.batch_idx[1:] >= both.batch_idx[:-1]).all())
    first = both.pair(0)
    torch.testing.assert_close(first.kpts0, ref.kpts0)
    torch.testing.assert_close(first.kpts1, ref.kpts1)
    assert int(both.counts()[1]) > 0


def test_deterministic_order(pair: tuple[np.ndarray, np.ndarray]) -> None:
    sift = SIFTMatcher(max_keypoints=512)
    a, b = sift(*pair), sift(*pair)
    assert torch.equal(a.kpts0, b.kpts0) and torch.equal(a.kpts1, b.kpts1)
    k = sift.detect(pair[0])
    i0, _, _, _ = sift.match_descriptors(k.desc, sift.detect(pair[1]).desc)
    assert bool((np.diff(i0) > 0).all())  # matches ordered by image-0 keypoint


def test_max_keypoints_keeps_the_strongest(pair: tuple[np.ndarray, np.ndarray]) -> None:
    all_kp = SIFTMatcher(max_keypoints=None).detect(pair[0])
    few = SIFTMatcher(max_keypoints=40).detect(pair[0])
    assert len(few.xy) == 40 < len(all_kp.xy)
    assert np.linalg.norm(few.desc, axis=1) == pytest.approx(1.0, abs=1e-5)


def test_ratio_test_matches_opencv_bfmatcher(pair: tuple[np.ndarray, np.ndarray]) -> None:
    sift = SIFTMatcher(max_keypoints=512, mutual=False)
    d0, d1 = sift.detect(pair[0]).desc, sift.detect(pair[1]).desc
    i0, i1, ratio, _ = sift.match_descriptors(d0, d1)
    knn = cv2.BFMatcher(cv2.NORM_L2).knnMatch(d0, d1, k=2)
    want = {(a.queryIdx, a.trainIdx) for a, b in knn if a.distance < 0.8 * b.distance}
    assert set(zip(i0.tolist(), i1.tolist())) == want
    assert bool((ratio < 0.8).all())


def test_mutual_check(pair: tuple[np.ndarray, np.ndarray]) -> None:
    sift = SIFTMatcher(max_keypoints=512, mutual=True)
    d0, d1 = sift.detect(pair[0]).desc, sift.detect(pair[1]).desc
    i0, i1, _, _ = sift.match_descriptors(d0, d1)
    nn10 = np.argmax(d0 @ d1.T, axis=0)
    assert np.array_equal(nn10[i1], i0)
    n_plain = len(SIFTMatcher(max_keypoints=512, mutual=False).match_descriptors(d0, d1)[0])
    assert 0 < len(i0) <= n_plain


def test_mask_on_padded_image_equals_unpadded(pair: tuple[np.ndarray, np.ndarray]) -> None:
    sift = SIFTMatcher(max_keypoints=512)
    h, w = pair[0].shape
    pad0 = np.zeros((h + 40, w + 56), np.uint8)
    pad0[:h, :w] = pair[0]
    mask0 = np.zeros(pad0.shape, bool)
    mask0[:h, :w] = True
    ref, padded = sift(*pair), sift(pad0, pair[1], mask0=mask0)
    torch.testing.assert_close(padded.kpts0, ref.kpts0)
    torch.testing.assert_close(padded.tau, ref.tau)


def test_blank_images_give_no_matches() -> None:
    m = SIFTMatcher()(np.zeros((64, 64), np.uint8), np.zeros((64, 64), np.uint8))
    assert len(m) == 0 and m.tau.shape == (0, TAU_CHANNELS)
    assert pad_matches(m, 8)["mask"].sum() == 0


def test_bad_inputs_raise() -> None:
    sift = SIFTMatcher()
    with pytest.raises(ValueError, match=r"\[0, 1\]"):
        sift(np.full((32, 32), 200.0), np.zeros((32, 32)))
    with pytest.raises(ValueError, match="grayscale"):
        sift(np.zeros((32, 32, 3), np.uint8), np.zeros((32, 32), np.uint8))
    with pytest.raises(ValueError, match="ratio"):
        SIFTMatcher(ratio=1.5)


def test_pad_matches_truncates_by_confidence_keeping_order() -> None:
    tau = torch.zeros(5, 4)
    tau[:, 0] = torch.tensor([0.1, 0.9, 0.5, 0.8, 0.2])
    kpts = torch.arange(10.0).reshape(5, 2)
    m = Matches(kpts, kpts + 100, torch.tensor([0, 0, 0, 0, 1]), tau, batch_size=3)
    out = pad_matches(m, max_matches=2)
    assert out["x0"].shape == (3, 2, 2) and out["tau"].shape == (3, 2, 4)
    assert out["num_matches"].tolist() == [4, 1, 0]
    assert out["mask"].tolist() == [[True, True], [True, False], [False, False]]
    torch.testing.assert_close(out["x0"][0], kpts[[1, 3]])  # top-2 confidence, in order
    torch.testing.assert_close(out["x1"][1, 0], kpts[4] + 100)
    assert float(out["x0"][2].abs().sum()) == 0.0
    assert pad_matches(m)["x0"].shape == (3, 4, 2)
    with pytest.raises(ValueError, match="batch_idx"):
        Matches(kpts, kpts, torch.tensor([0, 0, 0, 0, 3]), tau, batch_size=3)
