"""LoFTRMatcher: output contract, side features, thresholds and checkpoint loading.

Random weights (nothing is downloaded), 2 x (1, 1, 120, 160) images; coarse threshold 0 so
that the untrained dual softmax yields matches.
"""

from __future__ import annotations

from pathlib import Path

import pytest
import torch

from twoview.models.matchers import TAU_CHANNELS, LoFTRMatcher, Matches

H, W = 120, 160


class _NotAWeight:
    """A custom Python object: a pickle holding it is not weights-only."""

    def __init__(self) -> None:
        self.payload = [1, 2, 3]


def _make(seed: int = 0, **kwargs: object) -> LoFTRMatcher:
    torch.manual_seed(seed)
    kwargs.setdefault("coarse_threshold", 0.0)
    return LoFTRMatcher(**kwargs)


@pytest.fixture(scope="module")
def images() -> tuple[torch.Tensor, torch.Tensor]:
    """(2, 1, H, W) images in [0, 1]; image 1 is image 0 rolled by one coarse cell."""
    g = torch.Generator().manual_seed(0)
    im0 = torch.rand(2, 1, H, W, generator=g)
    return im0, torch.roll(im0, shifts=(8, 8), dims=(2, 3))


@pytest.fixture(scope="module")
def matcher() -> LoFTRMatcher:
    return _make()


@pytest.fixture(scope="module")
def matches(matcher: LoFTRMatcher, images: tuple[torch.Tensor, torch.Tensor]) -> Matches:
    return matcher(*images)


def test_output_contract(matches: Matches, matcher: LoFTRMatcher) -> None:
    assert isinstance(matches, Matches) and matches.batch_size == 2
    m = len(matches)
    assert m > 0
    assert matches.kpts0.shape == (m, 2) and matches.kpts0.dtype == torch.float32
    assert matches.kpts1.shape == (m, 2) and matches.kpts1.dtype == torch.float32
    assert matches.batch_idx.shape == (m,) and matches.batch_idx.dtype == torch.int64
    assert matches.tau.shape == (m, TAU_CHANNELS) and matches.tau.dtype == torch.float32
    assert bool((matches.batch_idx.diff() >= 0).all())
    for k in (matches.kpts0, matches.kpts1):
        assert bool((k >= -4).all()) and bool((k[:, 0] <= W + 4).all())
        assert bool((k[:, 1] <= H + 4).all())
    # kpts0 lie on the coarse grid, off the 2-cell border
    assert torch.equal(matches.kpts0 % 8, torch.zeros_like(matches.kpts0))
    assert float(matches.kpts0.min()) >= 16
    padded = matches.padded(16)
    assert padded["tau"].shape == (2, 16, TAU_CHANNELS)
    assert not matcher.training and not matcher.loftr.training


def test_tau_channels(matcher: LoFTRMatcher, matches: Matches,
                      images: tuple[torch.Tensor, torch.Tensor]) -> None:
    tau = matches.tau
    assert bool(torch.isfinite(tau).all())
    conf, d2, dcos, std = tau.unbind(1)
    assert bool((conf > 0).all()) and bool((conf <= 1).all())
    assert bool((d2 >= 0).all()) and bool((dcos >= -1e-6).all()) and bool((dcos <= 2).all())
    assert bool((std > 0).all()) and bool((std <= 2 + 1e-5).all())  # 2 axes, each <= 1
    raw = matcher.match_raw(*images)
    d0, d1 = raw["desc0"].double(), raw["desc1"].double()
    assert d0.shape == (len(matches), 256)
    torch.testing.assert_close(d2.double(), (d0 - d1).norm(dim=1), rtol=1e-4, atol=1e-4)
    # law of cosines ties the two distances together through the descriptor norms
    n0, n1 = d0.norm(dim=1), d1.norm(dim=1)
    d2_from_cos = (n0**2 + n1**2 - 2 * n0 * n1 * (1 - dcos.double())).clamp_min(0).sqrt()
    torch.testing.assert_close(d2.double(), d2_from_cos, rtol=1e-3, atol=1e-3)
    torch.testing.assert_close(conf, raw["conf"].float())
    torch.testing.assert_close(std, raw["std"].float())


def test_batch_idx_matches_single_pairs(matcher: LoFTRMatcher, matches: Matches,
                                        images: tuple[torch.Tensor, torch.Tensor]) -> None:
    im0, im1 = images
    assert set(matches.batch_idx.tolist()) <= {0, 1}
    for b in range(2):
        single = matcher(im0[b:b + 1], im1[b:b + 1])
        mine = matches.pair(b)
        assert len(single) == len(mine)
        torch.testing.assert_close(mine.kpts0, single.kpts0)
        torch.testing.assert_close(mine.kpts1, single.kpts1, rtol=1e-4, atol=1e-3)
        torch.testing.assert_close(mine.tau, single.tau, rtol=1e-3, atol=1e-3)


def test_coarse_threshold_and_border(matches: Matches,
                                     images: tuple[torch.Tensor, torch.Tensor]) -> None:
    high = _make(coarse_threshold=0.5)(*images)
    assert len(high) < len(matches)
    assert high.tau.shape == (len(high), TAU_CHANNELS)
    no_border = _make(border_removal=0)(*images)
    assert len(no_border) >= len(matches)


def test_masks_all_valid_equal_no_mask(matcher: LoFTRMatcher, matches: Matches,
                                       images: tuple[torch.Tensor, torch.Tensor]) -> None:
    ones = torch.ones(2, H, W, dtype=torch.bool)
    masked = matcher(*images, mask0=ones, mask1=ones)
    torch.testing.assert_close(masked.kpts0, matches.kpts0)
    torch.testing.assert_close(masked.tau, matches.tau, rtol=1e-4, atol=1e-4)


def test_official_checkpoint_round_trip(tmp_path: Path, matcher: LoFTRMatcher,
                                        matches: Matches,
                                        images: tuple[torch.Tensor, torch.Tensor]) -> None:
    path = tmp_path / "official.ckpt"
    sd = {"matcher." + k: v for k, v in matcher.loftr.state_dict().items()}
    torch.save({"state_dict": sd, "epoch": 3}, path)
    fresh = LoFTRMatcher(coarse_threshold=0.0, weights=path)  # other random init
    assert fresh.weights == str(path)
    out = fresh(*images)
    torch.testing.assert_close(out.kpts0, matches.kpts0)
    torch.testing.assert_close(out.kpts1, matches.kpts1)
    torch.testing.assert_close(out.tau, matches.tau)
    assert torch.equal(out.batch_idx, matches.batch_idx)


def test_kornia_format_and_own_state_dict_load(tmp_path: Path,
                                               matcher: LoFTRMatcher) -> None:
    for name, sd in (("kornia.pt", matcher.loftr.state_dict()), ("own.pt", matcher.state_dict())):
        torch.save(sd, tmp_path / name)
        fresh = _make(seed=1)
        fresh.load_weights(tmp_path / name)
        for k, v in matcher.loftr.state_dict().items():
            assert torch.equal(fresh.loftr.state_dict()[k], v), k


def test_wrong_key_raises(tmp_path: Path, matcher: LoFTRMatcher) -> None:
    sd = {"matcher." + k: v for k, v in matcher.loftr.state_dict().items()}
    sd["matcher.backbone.conv_extra.weight"] = sd.pop("matcher.backbone.conv1.weight")
    torch.save({"state_dict": sd}, tmp_path / "bad.ckpt")
    with pytest.raises(ValueError, match="backbone.conv1.weight") as err:
        _make().load_weights(tmp_path / "bad.ckpt")
    assert "backbone.conv_extra.weight" in str(err.value)
    assert "missing" in str(err.value) and "unexpected" in str(err.value)


def test_non_weights_only_pickle_refused(tmp_path: Path, matcher: LoFTRMatcher) -> None:
    path = tmp_path / "evil.ckpt"
    torch.save({"state_dict": matcher.loftr.state_dict(), "extra": _NotAWeight()}, path)
    with pytest.raises(ValueError, match="weights-only"):
        _make().load_weights(path)


def test_bad_arguments_and_train_mode() -> None:
    with pytest.raises(ValueError, match="config"):
        LoFTRMatcher(config="aerial")
    with pytest.raises(ValueError, match="border_removal"):
        LoFTRMatcher(border_removal=-1)
    m = _make()
    m.train()
    assert not m.loftr.training
    assert "coarse_threshold=0.0" in repr(m)
