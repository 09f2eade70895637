"""Tests for twoview.metrics.auroc against the pairwise definition."""

from __future__ import annotations

import pytest
import torch

from twoview.metrics import binary_auroc, channel_auroc


def _pairwise(s: torch.Tensor, y: torch.Tensor) -> float:
    d = s[y][:, None] - s[~y][None, :]
    return float(((d > 0).double() + 0.5 * (d == 0).double()).mean())


def test_matches_the_pairwise_definition_with_ties() -> None:
    g = torch.Generator().manual_seed(0)
    s = torch.randint(0, 5, (200,), generator=g).double()  # many ties
    y = torch.rand(200, generator=g) < 0.3
    assert binary_auroc(s, y) == pytest.approx(_pairwise(s, y), abs=1e-12)
    assert binary_auroc(-s, y) == pytest.approx(1 - _pairwise(s, y), abs=1e-12)


def test_extremes_and_errors() -> None:
    y = torch.tensor([True, True, False, False])
    assert binary_auroc(torch.tensor([3.0, 2.0, 1.0, 0.0]), y) == 1.0
    assert binary_auroc(torch.tensor([1.0, 1.0, 1.0, 1.0]), y) == 0.5
    with pytest.raises(ValueError, match="both classes"):
        binary_auroc(torch.ones(3), torch.ones(3, dtype=torch.bool))
    with pytest.raises(ValueError, match="finite"):
        binary_auroc(torch.tensor([float("nan"), 1.0]), torch.tensor([True, False]))


def test_channel_auroc_respects_the_mask() -> None:
    tau = torch.tensor([[[1.0, 0.0], [0.0, 1.0], [5.0, -5.0]]])
    inl = torch.tensor([[True, False, False]])
    mask = torch.tensor([[True, True, False]])
    assert channel_auroc(tau, inl, mask) == [1.0, 0.0]
