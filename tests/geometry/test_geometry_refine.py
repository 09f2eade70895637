"""refine_pose (robust LM on the Sampson error) and weighted_pose_from_essential."""

from __future__ import annotations

from types import SimpleNamespace

import pytest
import torch

from twoview.geometry import (
    pose_from_essential,
    refine_pose,
    relative_pose_error,
    weighted_eight_point,
    weighted_pose_from_essential,
)
from twoview.geometry import refine as refine_mod
from twoview.geometry.linalg import _skew
from twoview.geometry.pose import normalize_keypoints

f64 = torch.float64


def _batch(geo: SimpleNamespace, seeds: list[int], **scene_kw) -> dict[str, torch.Tensor]:
    scenes = [geo.make_scene(s, **scene_kw) for s in seeds]
    out = {k: geo.stack(scenes, k) for k in ("R", "t", "K0", "K1", "x0", "x1", "E")}
    out["inlier"] = geo.stack(scenes, "inlier", torch.bool)
    return out


def _perturb(R: torch.Tensor, t: torch.Tensor, deg: float) -> tuple[torch.Tensor, torch.Tensor]:
    axis = torch.nn.functional.normalize(torch.randn(R.shape[0], 3, dtype=f64), dim=-1)
    dR = torch.linalg.matrix_exp(_skew(axis * torch.deg2rad(torch.tensor(deg, dtype=f64))))
    dt = torch.nn.functional.normalize(torch.randn_like(t), dim=-1)
    return dR @ R, torch.nn.functional.normalize(t + 0.1 * dt, dim=-1)


def _max_err(R, t, b) -> torch.Tensor:  # noqa: ANN001
    eR, et = relative_pose_error(R, t, b["R"], b["t"])
    return torch.maximum(eR, et)


def test_jacobian_matches_forward_mode_autograd(geo: SimpleNamespace) -> None:
    b = _batch(geo, [1, 2, 3], n=40, noise_px=1.0)
    R, t = _perturb(b["R"], b["t"], 3.0)
    K0i, K1i = torch.linalg.inv(b["K0"]), torch.linalg.inv(b["K1"])
    x0h, x1h = refine_mod._homogeneous(b["x0"]), refine_mod._homogeneous(b["x1"])
    basis = refine_mod._tangent_basis(t)
    assert torch.allclose(basis.mT @ t[..., None], torch.zeros(3, 2, 1, dtype=f64), atol=1e-12)
    assert torch.allclose(basis.mT @ basis, torch.eye(2, dtype=f64).expand(3, 2, 2), atol=1e-12)

    def residual(delta: torch.Tensor) -> torch.Tensor:
        Rn = R + _skew(delta[:, :3]) @ R
        tn = t + (basis @ delta[:, 3:, None])[..., 0]
        return refine_mod._sampson_residual(refine_mod._fundamental(Rn, tn, K0i, K1i),
                                            x0h, x1h)[0]

    zero = torch.zeros(3, 5, dtype=f64)
    numeric = torch.stack([torch.func.jvp(residual, (zero,), (torch.eye(5, dtype=f64)[k]
                                                               .expand(3, 5),))[1]
                           for k in range(5)], dim=-1)
    terms = refine_mod._sampson_residual(refine_mod._fundamental(R, t, K0i, K1i), x0h, x1h)
    outer = (x1h[..., :, None] * x0h[..., None, :]).flatten(-2)
    analytic = refine_mod._sampson_jacobian(R, t, basis, K0i, K1i, x0h, x1h, outer, terms)
    assert analytic.shape == (3, 40, 5)
    assert float((analytic - numeric).abs().max()) < 1e-9 * float(numeric.abs().max())


def test_polish_recovers_the_pose_from_a_perturbed_start(geo: SimpleNamespace) -> None:
    b = _batch(geo, list(range(10, 18)), n=150, noise_px=0.5)
    R0, t0 = _perturb(b["R"], b["t"], 2.0)
    start = _max_err(R0, t0, b)
    w = torch.ones(8, 150, dtype=f64)
    R, t, cost = refine_pose(R0, t0, b["x0"], b["x1"], b["K0"], b["K1"], w, iterations=15)
    R_gt, t_gt, _ = refine_pose(b["R"], b["t"], b["x0"], b["x1"], b["K0"], b["K1"], w,
                                iterations=15)
    end = _max_err(R, t, b)
    assert float(start.min()) > 1.0
    assert float(end.max()) < 1.0, end  # noise level: 0.5 px on 150 matches
    # the same minimum as when started at the true pose
    assert float(relative_pose_error(R, t, R_gt, t_gt)[0].max()) < 1e-4
    assert float(relative_pose_error(R, t, R_gt, t_gt)[1].max()) < 1e-4
    assert torch.allclose(torch.det(R), torch.ones(8, dtype=f64), atol=1e-12)
    assert torch.allclose(t.norm(dim=-1), torch.ones(8, dtype=f64), atol=1e-12)
    assert bool(torch.isfinite(cost).all())


def test_cauchy_kernel_resists_unweighted_outliers(geo: SimpleNamespace) -> None:
    b = _batch(geo, list(range(20, 26)), n=200, noise_px=0.5, outlier_frac=0.3)
    R0, t0 = _perturb(b["R"], b["t"], 1.0)
    ones = torch.ones(6, 200, dtype=f64)
    args = (R0, t0, b["x0"], b["x1"], b["K0"], b["K1"], ones)
    robust = _max_err(*refine_pose(*args, iterations=15, kernel_px=1.0)[:2], b)
    plain = _max_err(*refine_pose(*args, iterations=15, kernel_px=None)[:2], b)
    inliers_only = _max_err(*refine_pose(*args[:6], b["inlier"].to(f64), iterations=15)[:2], b)
    assert float(robust.max()) < 1.5, robust
    assert float(plain.median()) > 3.0 * float(robust.median())
    assert float((robust - inliers_only).abs().max()) < 1.0


def test_polish_beats_the_linear_fit_on_the_inliers(geo: SimpleNamespace) -> None:
    """The 5-DoF Sampson fit is more accurate than the 8-point fit it starts from."""
    b = _batch(geo, list(range(30, 54)), n=60, noise_px=1.5)
    w = torch.ones(24, 60, dtype=f64)
    F = weighted_eight_point(b["x0"], b["x1"], w)
    E = b["K1"].mT @ F @ b["K0"]
    k0, k1 = normalize_keypoints(b["x0"], b["K0"]), normalize_keypoints(b["x1"], b["K1"])
    R_lin, t_lin = pose_from_essential(E, k0, k1)
    # a Cauchy scale above the 1.5 px noise: the default 1 px down-weights these inliers
    R, t, _ = refine_pose(R_lin, t_lin, b["x0"], b["x1"], b["K0"], b["K1"], w, kernel_px=2.0)
    linear, polished = _max_err(R_lin, t_lin, b), _max_err(R, t, b)
    assert float(polished.mean()) < 0.7 * float(linear.mean()), (polished.mean(), linear.mean())


def test_cost_never_rises_and_weightless_pairs_are_untouched(geo: SimpleNamespace) -> None:
    b = _batch(geo, [40, 41], n=50, noise_px=1.0, outlier_frac=0.5)
    R0, t0 = _perturb(b["R"], b["t"], 5.0)
    w = torch.rand(2, 50, dtype=f64)
    w[1, 4:] = 0.0  # 4 weighted matches: too few for 5 unknowns
    costs = [refine_pose(R0, t0, b["x0"], b["x1"], b["K0"], b["K1"], w, iterations=k)[2]
             for k in (1, 2, 4, 8)]
    assert all(bool((c1 <= c0 + 1e-12).all()) for c0, c1 in zip(costs, costs[1:], strict=False))
    R, t, _ = refine_pose(R0, t0, b["x0"], b["x1"], b["K0"], b["K1"], w)
    assert torch.equal(R[1], R0[1]) and torch.allclose(t[1], t0[1], atol=0)
    assert not torch.allclose(R[0], R0[0])


def test_batched_pairs_are_independent(geo: SimpleNamespace) -> None:
    b = _batch(geo, [50, 51, 52], n=80, noise_px=1.0, outlier_frac=0.2)
    R0, t0 = _perturb(b["R"], b["t"], 2.0)
    w = b["inlier"].to(f64)
    R, t, _ = refine_pose(R0, t0, b["x0"], b["x1"], b["K0"], b["K1"], w)
    s = slice(1, 2)
    R1, t1, _ = refine_pose(R0[s], t0[s], b["x0"][s], b["x1"][s], b["K0"][s], b["K1"][s], w[s])
    assert torch.allclose(R[s], R1, atol=1e-10) and torch.allclose(t[s], t1, atol=1e-10)


def test_zero_iterations_and_dtype(geo: SimpleNamespace) -> None:
    b = _batch(geo, [60], n=30)
    R32, t32 = b["R"].float(), (3.0 * b["t"]).float()
    R, t, _ = refine_pose(R32, t32, b["x0"].float(), b["x1"].float(), b["K0"].float(),
                          b["K1"].float(), torch.ones(1, 30), iterations=0)
    assert R.dtype == torch.float32 and torch.equal(R, R32)
    assert torch.allclose(t, t32 / 3.0, atol=1e-6)


def test_bad_arguments_are_rejected(geo: SimpleNamespace) -> None:
    b = _batch(geo, [61], n=30)
    args = [b["R"], b["t"], b["x0"], b["x1"], b["K0"], b["K1"], torch.ones(1, 30, dtype=f64)]
    with pytest.raises(ValueError, match="weights"):
        refine_pose(*args[:6], torch.ones(1, 29, dtype=f64))
    with pytest.raises(ValueError, match="non-negative"):
        refine_pose(*args[:6], -torch.ones(1, 30, dtype=f64))
    with pytest.raises(ValueError, match="non-negative"):
        refine_pose(*args[:6], torch.full((1, 30), float("nan"), dtype=f64))
    with pytest.raises(ValueError, match="kernel_px"):
        refine_pose(*args, kernel_px=0.0)
    with pytest.raises(ValueError, match="iterations"):
        refine_pose(*args, iterations=-1)
    with pytest.raises(TypeError, match="floating"):
        refine_pose(*args[:6], torch.ones(1, 30, dtype=torch.long))


def test_weighted_pose_without_polish_is_the_vote(geo: SimpleNamespace) -> None:
    b = _batch(geo, [70, 71], n=60, noise_px=1.0, outlier_frac=0.3)
    mask = torch.ones(2, 60, dtype=torch.bool)
    mask[0, 50:] = False
    gamma = torch.where(b["inlier"], 0.9, 0.1).to(f64)
    R, t = weighted_pose_from_essential(b["E"], b["x0"], b["x1"], b["K0"], b["K1"], gamma,
                                        mask, polish_iterations=0)
    k0, k1 = normalize_keypoints(b["x0"], b["K0"]), normalize_keypoints(b["x1"], b["K1"])
    R_ref, t_ref = pose_from_essential(b["E"], k0, k1, mask & (gamma > 0.5))
    assert torch.equal(R, R_ref) and torch.equal(t, t_ref)
    R_p, t_p = weighted_pose_from_essential(b["E"], b["x0"], b["x1"], b["K0"], b["K1"], gamma,
                                            mask, polish_iterations=4, polish_kernel_px=2.0)
    R_r, t_r, _ = refine_pose(R_ref, t_ref, b["x0"], b["x1"], b["K0"], b["K1"],
                              gamma * mask, iterations=4, kernel_px=2.0)
    assert torch.allclose(R_p, R_r, atol=1e-12) and torch.allclose(t_p, t_r, atol=1e-12)
    assert not torch.allclose(R_p, R_ref)
