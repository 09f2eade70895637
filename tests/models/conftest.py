"""Shared fixtures of the LoFTR supervision and loss tests: two rendered 120x160 pairs."""

from __future__ import annotations

import pytest
from torch.utils.data import default_collate

from twoview.data import RenderedTwoView
from twoview.models.matchers import coarse_supervision


@pytest.fixture(scope="module")
def batch() -> dict:
    ds = RenderedTwoView("train", seed=0, num_pairs=4, image_size=(120, 160))
    return default_collate([ds[0], ds[1]])


@pytest.fixture(scope="module")
def spv(batch: dict) -> dict:
    return coarse_supervision(batch)
