"""MatchedPairs' on-disk match cache and prepare() (no data on disk needed)."""

from __future__ import annotations

from pathlib import Path

import pytest
import torch

from twoview.data import MatchedPairs
from twoview.models.matchers import Matches


class CountingMatcher:
    """Deterministic fake matcher: matches depend on the image content and ``shift``."""

    name = "counting"

    def __init__(self, shift: float = 1.0) -> None:
        self.shift = float(shift)
        self.calls = 0

    def __call__(self, image0, image1, mask0=None, mask1=None) -> Matches:
        self.calls += 1
        base = float(image0.mean()) * 100
        k = torch.tensor([[10.0, 20.0], [30.0, 40.0], [50.0, 5.0]]) + base
        tau = torch.tensor([[0.9, 0, 0, 1], [0.5, 0, 0, 1], [0.7, 0, 0, 1]])
        return Matches(k, k + self.shift, torch.zeros(3, dtype=torch.int64), tau)

    def __repr__(self) -> str:
        return f"CountingMatcher(shift={self.shift})"


class TinyPairs:
    """Three image pairs with distinct content and ids containing a slash."""

    image_size = (24, 32)

    def __len__(self) -> int:
        return 3

    def __getitem__(self, i: int) -> dict:
        img = torch.full((1, 24, 32), 0.1 * (i + 1))
        return {"image0": img, "image1": img, "K0": torch.eye(3), "K1": torch.eye(3),
                "T_0to1": torch.eye(4), "pair_id": f"scene{i}/pair_{i}"}


def _all(ds: MatchedPairs) -> list[dict]:
    return [ds[i] for i in range(len(ds))]


def test_disk_cache_runs_the_matcher_once_across_passes_and_instances(tmp_path: Path) -> None:
    matcher = CountingMatcher()
    first = _all(MatchedPairs(TinyPairs(), matcher, max_matches=8, cache_dir=tmp_path))
    assert matcher.calls == 3
    ds = MatchedPairs(TinyPairs(), matcher, max_matches=8, cache_dir=tmp_path)
    second = _all(ds)
    second_again = _all(ds)
    assert matcher.calls == 3  # two more passes (a new instance: a new eval run), no matching
    for a, b, c in zip(first, second, second_again):
        for key in ("x0", "x1", "tau", "mask"):
            torch.testing.assert_close(a[key], b[key], rtol=0, atol=0)
            torch.testing.assert_close(a[key], c[key], rtol=0, atol=0)
        assert a["num_matches"] == b["num_matches"] == 3 and a["pair_id"] == b["pair_id"]
        assert "image0" not in b and b["K0"].shape == (3, 3)
    assert len(list(ds.cache_dir.glob("*.pt"))) == 3


def test_a_different_matcher_config_misses_the_cache(tmp_path: Path) -> None:
    a, b = CountingMatcher(shift=1.0), CountingMatcher(shift=2.0)
    ds_a = MatchedPairs(TinyPairs(), a, max_matches=8, cache_dir=tmp_path)
    ds_b = MatchedPairs(TinyPairs(), b, max_matches=8, cache_dir=tmp_path)
    assert ds_a.cache_key != ds_b.cache_key
    _all(ds_a)
    items = _all(ds_b)
    assert a.calls == 3 and b.calls == 3
    torch.testing.assert_close(items[0]["x1"][:3] - items[0]["x0"][:3],
                               torch.full((3, 2), 2.0))
    # the padded length and the border removal are part of the key as well
    keys = {MatchedPairs(TinyPairs(), a, max_matches=m, border_px=bp).cache_key
            for m, bp in [(8, 0.0), (16, 0.0), (8, 2.0)]}
    assert len(keys) == 3


def test_a_corrupt_cache_file_is_rematched(tmp_path: Path) -> None:
    matcher = CountingMatcher()
    ds = MatchedPairs(TinyPairs(), matcher, max_matches=8, cache_dir=tmp_path)
    _all(ds)
    path = sorted(ds.cache_dir.glob("*.pt"))[0]
    path.write_bytes(b"not a torch file")
    _all(MatchedPairs(TinyPairs(), matcher, max_matches=8, cache_dir=tmp_path))
    assert matcher.calls == 4


def test_a_matcher_without_a_stable_repr_is_not_disk_cached(tmp_path: Path) -> None:
    class Anonymous(CountingMatcher):
        __repr__ = object.__repr__

    ds = MatchedPairs(TinyPairs(), Anonymous(), max_matches=8, cache_dir=tmp_path)
    assert ds.cache_dir is None
    _all(ds)
    assert not list(tmp_path.iterdir())


def test_prepare_matches_up_front_with_a_bar(capsys: pytest.CaptureFixture) -> None:
    matcher = CountingMatcher()
    ds = MatchedPairs(TinyPairs(), matcher, max_matches=8)
    ds.prepare(max_pairs=2, progress=True)
    assert matcher.calls == 2 and "matching" in capsys.readouterr().err
    _all(ds)
    assert matcher.calls == 3  # the prepared pairs came from the memory cache
