"""minimal_sample_fundamentals and msac_cost (hypothesize-and-verify building blocks)."""

from __future__ import annotations

from types import SimpleNamespace

import pytest
import torch

from twoview.geometry import normalize_points, sampson_distance
from twoview.geometry.hypotheses import minimal_sample_fundamentals, msac_cost

f64 = torch.float64


def _pixels_of_frame(F_c: torch.Tensor, T0: torch.Tensor, T1: torch.Tensor) -> torch.Tensor:
    return T1[:, None].mT @ F_c @ T0[:, None]


def test_clean_samples_recover_the_true_f(geo: SimpleNamespace) -> None:
    scenes = [geo.make_scene(s, n=60) for s in (1, 2)]
    x0, x1 = geo.stack(scenes, "x0"), geo.stack(scenes, "x1")
    c0, T0 = normalize_points(x0)
    c1, T1 = normalize_points(x1)
    idx = torch.stack([torch.randperm(60)[:8] for _ in range(2 * 5)]).reshape(2, 5, 8)
    F_c, ok = minimal_sample_fundamentals(c0, c1, idx)
    assert F_c.shape == (2, 5, 3, 3) and F_c.dtype == f64 and bool(ok.all())
    assert torch.linalg.matrix_rank(F_c.reshape(-1, 3, 3)).eq(2).all()
    F = _pixels_of_frame(F_c, T0, T1)
    for b in range(2):
        d = sampson_distance(x0[b : b + 1].expand(5, -1, -1), x1[b : b + 1].expand(5, -1, -1),
                             F[b])
        assert float(d.max()) < 1e-6  # every match, not only the 8 sampled ones


def test_repeated_index_is_flagged(geo: SimpleNamespace) -> None:
    s = geo.make_scene(3, n=40)
    x0, x1 = geo.stack([s], "x0"), geo.stack([s], "x1")
    c0, _ = normalize_points(x0)
    c1, _ = normalize_points(x1)
    idx = torch.tensor([[[0, 1, 2, 3, 4, 5, 6, 7], [0, 0, 1, 2, 3, 4, 5, 6]]])
    F_c, ok = minimal_sample_fundamentals(c0, c1, idx)
    assert ok.tolist() == [[True, False]]
    assert bool(torch.isfinite(F_c).all())


@pytest.mark.parametrize(("idx", "message"), [
    (torch.zeros(1, 2, 7, dtype=torch.int64), "k >= 8"),
    (torch.zeros(1, 2, 8, dtype=torch.int32), "int64"),
    (torch.zeros(2, 2, 8, dtype=torch.int64), "idx"),
])
def test_bad_indices(idx: torch.Tensor, message: str) -> None:
    x = torch.rand(1, 20, 2, dtype=f64)
    with pytest.raises(ValueError, match=message):
        minimal_sample_fundamentals(x, x, idx)


def test_msac_cost_by_hand() -> None:
    # F = [e2]_x: x1^T F x0 = x0_x - x1_x ... use F with residual r = y1 - y0 (a pure
    # horizontal translation); the Sampson distance is |y1 - y0| / sqrt(2)
    F = torch.tensor([[0.0, 0.0, 0.0], [0.0, 0.0, -1.0], [0.0, 1.0, 0.0]], dtype=f64)
    x0 = torch.zeros(1, 4, 2, dtype=f64)
    x1 = torch.tensor([[[3.0, 0.0], [1.0, 2.0 ** 0.5], [0.0, 10.0], [0.0, 100.0]]], dtype=f64)
    mask = torch.tensor([[True, True, True, False]])
    d = sampson_distance(x0, x1, F[None])
    assert torch.allclose(d, torch.tensor([[0.0, 1.0, 10 / 2 ** 0.5, 100 / 2 ** 0.5]], dtype=f64))
    cost = msac_cost(F[None, None], x0, x1, mask, threshold=2.0)
    assert torch.allclose(cost, torch.tensor([[0.0 + 1.0 + 4.0]], dtype=f64))
    weighted = msac_cost(F[None, None], x0, x1, mask, 2.0,
                         weights=torch.tensor([[1.0, 0.5, 0.25, 1.0]], dtype=f64))
    assert torch.allclose(weighted, torch.tensor([[0.5 + 1.0]], dtype=f64))


def test_msac_cost_chunks_agree_and_differentiate() -> None:
    torch.manual_seed(0)
    F = torch.randn(2, 7, 3, 3, dtype=f64, requires_grad=True)
    x0, x1 = torch.rand(2, 30, 2, dtype=f64) * 100, torch.rand(2, 30, 2, dtype=f64) * 100
    mask = torch.rand(2, 30) > 0.2
    full = msac_cost(F, x0, x1, mask, 5.0, chunk=128)
    assert torch.allclose(full, msac_cost(F, x0, x1, mask, 5.0, chunk=3))
    full.sum().backward()
    assert F.grad is not None and bool(torch.isfinite(F.grad).all()) and F.grad.abs().sum() > 0
    with pytest.raises(ValueError, match="threshold"):
        msac_cost(F, x0, x1, mask, 0.0)
