"""Shared fixtures of the model tests: two rendered 120x160 pairs (LoFTR supervision and
loss tests) and a one-thread guard."""

from __future__ import annotations

import pytest
import torch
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


@pytest.fixture
def one_thread():
    """Tiny tensors on 2 shared cores: intra-op threading only adds contention."""
    n = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(n)
