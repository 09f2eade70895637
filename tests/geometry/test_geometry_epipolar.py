"""design_matrix, normalize_points, weighted_eight_point, distances, E <-> F conversions."""

from __future__ import annotations

import math
from types import SimpleNamespace

import cv2
import kornia.geometry.epipolar as KE
import pytest
import torch
from torch.autograd import gradcheck

from twoview.geometry import (
    design_matrix,
    essential_from_fundamental,
    fundamental_from_essential,
    normalize_points,
    sampson_distance,
    symmetric_epipolar_distance,
    weighted_eight_point,
)

f64 = torch.float64


def _unit_sign(F: torch.Tensor) -> torch.Tensor:
    flat = F.flatten(-2) / F.flatten(-2).norm(dim=-1, keepdim=True)
    sign = flat.gather(-1, flat.abs().argmax(-1, keepdim=True)).sign()
    return (flat * sign).unflatten(-1, (3, 3))


class TestDesignMatrix:
    def test_row_layout(self) -> None:
        x0 = torch.tensor([[[2.0, 3.0]]])
        x1 = torch.tensor([[[5.0, 7.0]]])
        expected = torch.tensor([[[10.0, 15.0, 5.0, 14.0, 21.0, 7.0, 2.0, 3.0, 1.0]]])
        torch.testing.assert_close(design_matrix(x0, x1), expected)

    @pytest.mark.parametrize("batch, n", [(1, 1), (2, 8), (3, 17)])
    def test_shape(self, batch: int, n: int) -> None:
        A = design_matrix(torch.randn(batch, n, 2), torch.randn(batch, n, 2))
        assert A.shape == (batch, n, 9) and A.dtype == torch.float32

    def test_epipolar_constraint(self, geo: SimpleNamespace) -> None:
        scenes = [geo.make_scene(s, 30) for s in range(2)]
        x0, x1, F = geo.stack(scenes, "x0"), geo.stack(scenes, "x1"), geo.stack(scenes, "F")
        r = design_matrix(x0, x1) @ F.flatten(-2)[..., None]
        h0 = torch.cat([x0, torch.ones_like(x0[..., :1])], -1)
        h1 = torch.cat([x1, torch.ones_like(x1[..., :1])], -1)
        direct = torch.einsum("bni,bij,bnj->bn", h1, F, h0)
        torch.testing.assert_close(r[..., 0], direct)
        assert r.abs().max() < 1e-9

    def test_bad_shape(self) -> None:
        with pytest.raises(ValueError, match="x1: expected shape"):
            design_matrix(torch.zeros(1, 5, 2), torch.zeros(1, 4, 2))
        with pytest.raises(ValueError, match="x0: expected shape"):
            design_matrix(torch.zeros(5, 2), torch.zeros(1, 5, 2))


class TestNormalizePoints:
    @pytest.mark.parametrize("batch, n", [(1, 3), (4, 25)])
    def test_unweighted(self, batch: int, n: int) -> None:
        x = 300 * torch.rand(batch, n, 2, dtype=f64) + 50
        xn, T = normalize_points(x)
        assert xn.shape == (batch, n, 2) and T.shape == (batch, 3, 3)
        torch.testing.assert_close(xn.mean(1), torch.zeros(batch, 2, dtype=f64))
        torch.testing.assert_close(
            xn.norm(dim=-1).mean(1), torch.full((batch,), math.sqrt(2), dtype=f64)
        )
        xh = torch.cat([x, torch.ones_like(x[..., :1])], -1)
        torch.testing.assert_close((xh @ T.mT)[..., :2], xn)

    def test_zero_weights_are_ignored(self) -> None:
        x = 300 * torch.rand(2, 20, 2, dtype=f64)
        w = torch.rand(2, 20, dtype=f64) + 0.1
        w[:, 12:] = 0
        x_pad = x.clone()
        x_pad[:, 12:] = 1e4  # far-away padding must not move the centroid
        _, T_w = normalize_points(x_pad, w)
        _, T_sub = normalize_points(x[:, :12], w[:, :12])
        torch.testing.assert_close(T_w, T_sub)
        _, T_unit = normalize_points(x_pad, (w > 0).to(f64))
        _, T_plain = normalize_points(x[:, :12])
        torch.testing.assert_close(T_unit, T_plain)

    def test_degenerate_is_finite(self) -> None:
        xn, T = normalize_points(torch.ones(1, 5, 2), torch.zeros(1, 5))
        assert torch.isfinite(xn).all() and torch.isfinite(T).all()

    def test_bad_shape(self) -> None:
        with pytest.raises(ValueError, match="weights: expected shape"):
            normalize_points(torch.zeros(2, 5, 2), torch.ones(2, 4))


class TestWeightedEightPoint:
    def test_smoke(self) -> None:
        F = weighted_eight_point(torch.randn(1, 8, 2), torch.randn(1, 8, 2))
        assert F.shape == (1, 3, 3) and F.dtype == torch.float32

    @pytest.mark.parametrize("batch, n", [(1, 8), (3, 40)])
    @pytest.mark.parametrize("dtype", [torch.float32, f64])
    def test_shape_dtype_gauge(
        self, geo: SimpleNamespace, batch: int, n: int, dtype: torch.dtype
    ) -> None:
        scenes = [geo.make_scene(s, n, noise_px=0.5) for s in range(batch)]
        F = weighted_eight_point(geo.stack(scenes, "x0", dtype), geo.stack(scenes, "x1", dtype))
        assert F.shape == (batch, 3, 3) and F.dtype == dtype
        torch.testing.assert_close(F.flatten(1).norm(dim=1), torch.ones(batch, dtype=dtype))
        flat = F.flatten(1)
        assert (flat.gather(1, flat.abs().argmax(1, keepdim=True)) > 0).all()
        assert torch.linalg.svdvals(F.double())[:, 2].max() < 1e-6

    def test_matches_opencv_8point(self, geo: SimpleNamespace) -> None:
        for seed in range(3):
            s = geo.make_scene(seed, 60, noise_px=1.0)
            F_cv, _ = cv2.findFundamentalMat(s["x0"], s["x1"], cv2.FM_8POINT)
            F = weighted_eight_point(geo.stack([s], "x0"), geo.stack([s], "x1"))
            # Compare in K-normalised units, where all entries are O(1).
            K0, K1 = geo.stack([s], "K0"), geo.stack([s], "K1")
            E = _unit_sign(K1.mT @ F @ K0)
            E_cv = _unit_sign(K1.mT @ torch.from_numpy(F_cv)[None] @ K0)
            torch.testing.assert_close(E, E_cv, atol=1e-6, rtol=0)
            torch.testing.assert_close(
                F, _unit_sign(torch.from_numpy(F_cv)[None]), atol=1e-7, rtol=0
            )

    def test_noise_free_recovers_gt(self, geo: SimpleNamespace) -> None:
        scenes = [geo.make_scene(s, 20) for s in range(3)]
        F = weighted_eight_point(geo.stack(scenes, "x0"), geo.stack(scenes, "x1"))
        torch.testing.assert_close(F, geo.stack(scenes, "F"), atol=1e-9, rtol=0)

    def test_zero_weight_outliers(self, geo: SimpleNamespace) -> None:
        scenes = [geo.make_scene(s, 60, outlier_frac=0.4) for s in range(2)]
        x0, x1 = geo.stack(scenes, "x0"), geo.stack(scenes, "x1")
        F_gt = geo.stack(scenes, "F")
        inlier = geo.stack(scenes, "inlier")
        F_bad = weighted_eight_point(x0, x1)
        assert (F_bad - F_gt).abs().max() > 1e-3
        w = inlier * (0.5 + torch.rand(2, 60, dtype=f64))
        F = weighted_eight_point(x0, x1, w)
        torch.testing.assert_close(F, F_gt, atol=1e-9, rtol=0)

    def test_weights_scale_rows(self, geo: SimpleNamespace) -> None:
        # A non-uniform weight changes the solution; a global scale of the weights does not.
        s = geo.make_scene(7, 20, noise_px=1.0)
        x0, x1 = geo.stack([s], "x0"), geo.stack([s], "x1")
        w = torch.ones(1, 20, dtype=f64)
        w[0, 0] = 3.0
        F_w = weighted_eight_point(x0, x1, w)
        F_1 = weighted_eight_point(x0, x1)
        assert (F_w - F_1).abs().max() > 1e-8
        torch.testing.assert_close(weighted_eight_point(x0, x1, 5 * w), F_w)

    def test_gradcheck(self, geo: SimpleNamespace) -> None:
        scenes = [geo.make_scene(s, 12, noise_px=1.0) for s in range(2)]
        # O(1) coordinates keep finite differences well conditioned.
        x0 = (geo.stack(scenes, "x0") / 300).requires_grad_()
        x1 = (geo.stack(scenes, "x1") / 300).requires_grad_()
        w = (0.5 + torch.rand(2, 12, dtype=f64)).requires_grad_()
        assert gradcheck(weighted_eight_point, (x0, x1, w))

    def test_gradient_noise_free_finite(self, geo: SimpleNamespace) -> None:
        s = geo.make_scene(3, 16)
        x0 = geo.stack([s], "x0").requires_grad_()
        w = torch.ones(1, 16, dtype=f64, requires_grad=True)
        F = weighted_eight_point(x0, geo.stack([s], "x1"), w)
        (F * torch.randn_like(F)).sum().backward()
        assert torch.isfinite(x0.grad).all() and torch.isfinite(w.grad).all()

    def test_bad_input(self) -> None:
        with pytest.raises(ValueError, match="x0: expected shape"):
            weighted_eight_point(torch.zeros(1, 7, 2), torch.zeros(1, 7, 2))
        with pytest.raises(ValueError, match="weights: expected shape"):
            weighted_eight_point(torch.zeros(1, 9, 2), torch.zeros(1, 9, 2), torch.ones(9))
        with pytest.raises(ValueError, match=r"x1: expected shape \(B=2, N=9, 2\)"):
            weighted_eight_point(torch.zeros(2, 9, 2), torch.zeros(1, 9, 2))


class TestDistances:
    # F of a pure x-translation: epipolar lines are the rows y = const, r = y0 - y1.
    F_TX = torch.tensor([[[0.0, 0.0, 0.0], [0.0, 0.0, -1.0], [0.0, 1.0, 0.0]]], dtype=f64)

    def test_closed_form(self) -> None:
        x0 = torch.tensor([[[10.0, 5.0], [3.0, -2.0], [0.0, 0.0]]], dtype=f64)
        x1 = torch.tensor([[[40.0, 8.0], [1.0, -2.0], [7.0, -4.0]]], dtype=f64)
        dy = (x0[..., 1] - x1[..., 1]).abs()
        torch.testing.assert_close(sampson_distance(x0, x1, self.F_TX), dy / math.sqrt(2))
        torch.testing.assert_close(
            sampson_distance(x0, x1, self.F_TX, squared=True), dy.square() / 2
        )
        torch.testing.assert_close(
            symmetric_epipolar_distance(x0, x1, self.F_TX), math.sqrt(2) * dy
        )
        torch.testing.assert_close(
            symmetric_epipolar_distance(x0, x1, self.F_TX, squared=True), 2 * dy.square()
        )

    @pytest.mark.parametrize("batch, n", [(1, 1), (3, 12)])
    @pytest.mark.parametrize("fn", [sampson_distance, symmetric_epipolar_distance])
    def test_shape(self, fn, batch: int, n: int) -> None:  # noqa: ANN001
        d = fn(torch.randn(batch, n, 2), torch.randn(batch, n, 2), torch.randn(batch, 3, 3))
        assert d.shape == (batch, n) and d.dtype == torch.float32 and (d >= 0).all()

    def test_kornia_convention(self, geo: SimpleNamespace) -> None:
        s = geo.make_scene(4, 30, noise_px=2.0)
        x0, x1, F = geo.stack([s], "x0"), geo.stack([s], "x1"), geo.stack([s], "F")
        ours = sampson_distance(x0, x1, F, squared=True)
        torch.testing.assert_close(ours, KE.sampson_epipolar_distance(x0, x1, F, eps=0.0))
        assert not torch.allclose(ours, KE.sampson_epipolar_distance(x1, x0, F, eps=0.0))
        ours_sym = symmetric_epipolar_distance(x0, x1, F, squared=True)
        torch.testing.assert_close(ours_sym, KE.symmetrical_epipolar_distance(x0, x1, F, eps=0.0))
        # Pixel noise of 2 px per coordinate gives an O(1-3) px error, GT F on clean data ~0.
        assert 0.3 < sampson_distance(x0, x1, F).mean() < 5
        clean = geo.make_scene(4, 30)
        d = sampson_distance(geo.stack([clean], "x0"), geo.stack([clean], "x1"), F)
        assert d.max() < 1e-8

    @pytest.mark.parametrize("fn", [sampson_distance, symmetric_epipolar_distance])
    def test_gradient_finite_at_zero_residual(self, fn, geo: SimpleNamespace) -> None:  # noqa: ANN001
        s = geo.make_scene(5, 10)
        x0 = geo.stack([s], "x0").requires_grad_()
        F = geo.stack([s], "F").requires_grad_()
        fn(x0, geo.stack([s], "x1"), F).sum().backward()
        assert torch.isfinite(x0.grad).all() and torch.isfinite(F.grad).all()
        Z = torch.zeros(1, 3, 3, dtype=f64, requires_grad=True)
        d = fn(x0.detach(), geo.stack([s], "x1"), Z)
        d.sum().backward()
        assert torch.isfinite(d).all() and torch.isfinite(Z.grad).all()

    @pytest.mark.parametrize("fn", [sampson_distance, symmetric_epipolar_distance])
    def test_gradcheck(self, fn, geo: SimpleNamespace) -> None:  # noqa: ANN001
        s = geo.make_scene(6, 12, noise_px=2.0)
        x0 = (geo.stack([s], "x0") / 300).requires_grad_()
        x1 = (geo.stack([s], "x1") / 300).requires_grad_()
        F = torch.randn(1, 3, 3, dtype=f64, requires_grad=True)
        assert gradcheck(lambda a, b, f: fn(a, b, f), (x0, x1, F))

    def test_bad_shape(self) -> None:
        with pytest.raises(ValueError, match="F: expected shape"):
            sampson_distance(torch.zeros(1, 4, 2), torch.zeros(1, 4, 2), torch.zeros(1, 9))
        with pytest.raises(ValueError, match="F: expected shape"):
            symmetric_epipolar_distance(
                torch.zeros(2, 4, 2), torch.zeros(2, 4, 2), torch.zeros(1, 3, 3)
            )


class TestEssentialFundamental:
    def test_round_trip(self, geo: SimpleNamespace) -> None:
        scenes = [geo.make_scene(s) for s in range(3)]
        K0, K1 = geo.stack(scenes, "K0"), geo.stack(scenes, "K1")
        F_gt, E_gt = geo.stack(scenes, "F"), geo.stack(scenes, "E")
        E = essential_from_fundamental(F_gt, K0, K1)
        torch.testing.assert_close(_unit_sign(E), E_gt)
        F = fundamental_from_essential(E, K0, K1)
        torch.testing.assert_close(F, F_gt)
        # The converted E satisfies the constraint on K-normalised points.
        x0n, x1n = geo.stack(scenes, "x0n"), geo.stack(scenes, "x1n")
        r = design_matrix(x0n, x1n) @ E.flatten(-2)[..., None]
        assert r.abs().max() < 1e-12

    @pytest.mark.parametrize("dtype", [torch.float32, f64])
    def test_dtype(self, geo: SimpleNamespace, dtype: torch.dtype) -> None:
        s = geo.make_scene(0)
        K0, K1, F = (geo.stack([s], k, dtype) for k in ("K0", "K1", "F"))
        F2 = fundamental_from_essential(essential_from_fundamental(F, K0, K1), K0, K1)
        assert F2.dtype == dtype
        torch.testing.assert_close(F2, F, atol=1e-6, rtol=1e-4)

    def test_bad_shape(self) -> None:
        K = torch.eye(3)[None]
        with pytest.raises(ValueError, match="K1: expected shape"):
            essential_from_fundamental(torch.zeros(1, 3, 3), K, torch.eye(3))
        with pytest.raises(ValueError, match="E: expected shape"):
            fundamental_from_essential(torch.zeros(1, 3, 4), K, K)
        with pytest.raises(ValueError, match=r"K0: expected shape \(B=2, 3, 3\)"):
            fundamental_from_essential(torch.zeros(2, 3, 3), K, K)


def test_float_type_guard() -> None:
    with pytest.raises(TypeError, match="x0: expected a floating-point tensor"):
        design_matrix(torch.zeros(1, 3, 2, dtype=torch.int64), torch.zeros(1, 3, 2))


def test_normalize_points_accepts_a_bool_mask() -> None:
    x = torch.randn(2, 12, 2, dtype=torch.float64) * 100
    mask = torch.rand(2, 12) > 0.3
    xb, Tb = normalize_points(x, mask)
    xf, Tf = normalize_points(x, mask.double())
    torch.testing.assert_close(Tb, Tf)
    torch.testing.assert_close(xb, xf)
