"""pose_from_essential (vs OpenCV recoverPose, gradients at true E) and relative_pose_error."""

from __future__ import annotations

import math
from types import SimpleNamespace

import cv2
import numpy as np
import pytest
import torch
from torch.autograd import gradcheck

from twoview.geometry import (
    normalize_keypoints,
    pose_from_essential,
    pose_from_fundamental,
    relative_pose_error,
    skew,
    weighted_eight_point,
)

f64 = torch.float64


def _cv_pose(E: np.ndarray, x0n: np.ndarray, x1n: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    _, R, t, _ = cv2.recoverPose(E, x0n, x1n, np.eye(3))
    return R, t.ravel()


class TestPoseFromEssential:
    def test_smoke(self) -> None:
        R, t = pose_from_essential(torch.randn(1, 3, 3), torch.randn(1, 5, 2), torch.randn(1, 5, 2))
        assert R.shape == (1, 3, 3) and t.shape == (1, 3)

    @pytest.mark.parametrize("batch, n", [(1, 5), (4, 30)])
    @pytest.mark.parametrize("dtype", [torch.float32, f64])
    def test_recovers_gt(
        self, geo: SimpleNamespace, batch: int, n: int, dtype: torch.dtype
    ) -> None:
        scenes = [geo.make_scene(s, n) for s in range(batch)]
        E = geo.stack(scenes, "E", dtype)
        R, t = pose_from_essential(
            E, geo.stack(scenes, "x0n", dtype), geo.stack(scenes, "x1n", dtype)
        )
        assert R.dtype == dtype and t.dtype == dtype
        tol = 1e-5 if dtype == torch.float32 else 1e-10
        torch.testing.assert_close(R, geo.stack(scenes, "R", dtype), atol=tol, rtol=0)
        torch.testing.assert_close(t, geo.stack(scenes, "t", dtype), atol=tol, rtol=0)
        # The scale and sign of E do not matter.
        R2, t2 = pose_from_essential(-3.0 * E, geo.stack(scenes, "x0n", dtype),
                                     geo.stack(scenes, "x1n", dtype))  # fmt: skip
        torch.testing.assert_close(R2, R, atol=tol, rtol=0)
        torch.testing.assert_close(t2, t, atol=tol, rtol=0)

    def test_matches_opencv_recover_pose(self, geo: SimpleNamespace) -> None:
        for seed in range(4):
            s = geo.make_scene(seed, 60, noise_px=1.0)
            K0, K1 = s["K0"], s["K1"]
            x0n = (s["x0"] - K0[:2, 2]) / np.diag(K0)[:2]
            x1n = (s["x1"] - K1[:2, 2]) / np.diag(K1)[:2]
            # Noisy E: rank 2 with sigma_1 != sigma_2, and a full-rank perturbation of it.
            E8 = weighted_eight_point(torch.from_numpy(x0n)[None], torch.from_numpy(x1n)[None])
            for E in (
                E8[0].numpy(),
                E8[0].numpy() + 0.02 * np.random.default_rng(seed).normal(size=(3, 3)),
            ):
                R_cv, t_cv = _cv_pose(E, x0n, x1n)
                R, t = pose_from_essential(torch.from_numpy(E)[None], torch.from_numpy(x0n)[None],
                                           torch.from_numpy(x1n)[None])  # fmt: skip
                np.testing.assert_allclose(R[0].numpy(), R_cv, atol=1e-9)
                np.testing.assert_allclose(t[0].numpy(), t_cv, atol=1e-9)

    def test_mask_restricts_the_vote(self, geo: SimpleNamespace) -> None:
        s = geo.make_scene(11, 30)
        R_gt, t_gt = s["R"], s["t"]
        # Decoys satisfy the same epipolar constraint but lie in front of both cameras
        # for (R, -t), so they out-vote the true matches unless masked.
        X0 = np.c_[np.random.default_rng(0).uniform(-1, 1, (40, 2)), np.full(40, 6.0)]
        X1 = X0 @ R_gt.T - t_gt
        assert (X1[:, 2] > 0).all()
        x0n = np.concatenate([s["x0n"], X0[:, :2] / X0[:, 2:]])[None]
        x1n = np.concatenate([s["x1n"], X1[:, :2] / X1[:, 2:]])[None]
        E, x0n, x1n = geo.stack([s], "E"), torch.from_numpy(x0n), torch.from_numpy(x1n)
        _, t_all = pose_from_essential(E, x0n, x1n)
        torch.testing.assert_close(t_all[0], torch.from_numpy(-t_gt))
        mask = torch.zeros(1, 70, dtype=torch.bool)
        mask[:, :30] = True
        R, t = pose_from_essential(E, x0n, x1n, mask)
        torch.testing.assert_close(R[0], torch.from_numpy(R_gt))
        torch.testing.assert_close(t[0], torch.from_numpy(t_gt))

    def test_gradcheck_true_essential(self, geo: SimpleNamespace) -> None:
        scenes = [geo.make_scene(s, 15) for s in range(2)]
        E = geo.stack(scenes, "E")
        sv = torch.linalg.svdvals(E)
        assert (sv[:, 0] - sv[:, 1]).abs().max() < 1e-14  # two equal singular values
        x0n, x1n = geo.stack(scenes, "x0n"), geo.stack(scenes, "x1n")
        E.requires_grad_()
        assert gradcheck(lambda e: pose_from_essential(e, x0n, x1n), (E,))
        R, t = pose_from_essential(E, x0n, x1n)
        ((R * torch.randn_like(R)).sum() + (t * torch.randn_like(t)).sum()).backward()
        assert torch.isfinite(E.grad).all()

    def test_gradcheck_true_essential_built_from_pose(self) -> None:
        # E = [t]_x R straight from a pose, so sigma_1 = sigma_2 = 1 to machine precision.
        R = torch.linalg.matrix_exp(skew(torch.tensor([[0.1, 0.3, -0.2]], dtype=f64)))
        t = torch.tensor([[0.6, 0.0, 0.8]], dtype=f64)
        E = (skew(t) @ R).requires_grad_()
        X0 = torch.cat(
            [torch.rand(1, 12, 2, dtype=f64) * 2 - 1, torch.full((1, 12, 1), 5.0, dtype=f64)], -1
        )
        X1 = X0 @ R.mT + t[:, None]
        x0n, x1n = X0[..., :2] / X0[..., 2:], X1[..., :2] / X1[..., 2:]
        R_est, t_est = pose_from_essential(E, x0n, x1n)
        torch.testing.assert_close(R_est, R)
        torch.testing.assert_close(t_est, t)
        assert gradcheck(lambda e: pose_from_essential(e, x0n, x1n), (E,))

    def test_gradcheck_noisy_essential(self, geo: SimpleNamespace) -> None:
        s = geo.make_scene(5, 15)
        E = (geo.stack([s], "E") + 0.05 * torch.randn(1, 3, 3, dtype=f64)).requires_grad_()
        x0n, x1n = geo.stack([s], "x0n"), geo.stack([s], "x1n")
        assert gradcheck(lambda e: pose_from_essential(e, x0n, x1n), (E,))

    def test_degenerate_is_finite(self) -> None:
        E = torch.zeros(1, 3, 3, dtype=f64, requires_grad=True)
        R, t = pose_from_essential(
            E, torch.rand(1, 6, 2, dtype=f64), torch.rand(1, 6, 2, dtype=f64)
        )
        (R.sum() + t.sum()).backward()
        assert torch.isfinite(R).all() and torch.isfinite(t).all() and torch.isfinite(E.grad).all()

    def test_bad_input(self) -> None:
        x = torch.zeros(1, 5, 2)
        with pytest.raises(ValueError, match="E: expected shape"):
            pose_from_essential(torch.zeros(1, 9), x, x)
        with pytest.raises(ValueError, match="x1n: expected shape"):
            pose_from_essential(torch.zeros(1, 3, 3), x, torch.zeros(1, 6, 2))
        with pytest.raises(ValueError, match="mask: expected shape"):
            pose_from_essential(torch.zeros(1, 3, 3), x, x, torch.ones(1, 4, dtype=torch.bool))


def _rot_z(deg: float) -> torch.Tensor:
    c, s = math.cos(math.radians(deg)), math.sin(math.radians(deg))
    return torch.tensor([[[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]]], dtype=f64)


def _loftr_errors(
    R: np.ndarray, t: np.ndarray, R_gt: np.ndarray, t_gt: np.ndarray
) -> tuple[float, float]:
    """LoFTR's relative_pose_error, re-typed (t error folded to [0, 90]°)."""
    cos_t = np.clip(np.dot(t, t_gt) / (np.linalg.norm(t) * np.linalg.norm(t_gt)), -1.0, 1.0)
    err_t = np.rad2deg(np.arccos(cos_t))
    err_t = min(err_t, 180 - err_t)
    cos_r = np.clip((np.trace(R.T @ R_gt) - 1) / 2, -1.0, 1.0)
    return float(np.rad2deg(np.abs(np.arccos(cos_r)))), float(err_t)


class TestRelativePoseError:
    I3 = torch.eye(3, dtype=f64)[None]
    T = torch.tensor([[1.0, 0.0, 0.0]], dtype=f64)

    def test_hand_computed(self) -> None:
        err_R, err_t = relative_pose_error(_rot_z(90), self.T, self.I3, self.T)
        torch.testing.assert_close(err_R, torch.tensor([90.0], dtype=f64))
        torch.testing.assert_close(err_t, torch.tensor([0.0], dtype=f64))
        cases = [
            ([-2.0, 0.0, 0.0], 0.0),
            ([0.0, 3.0, 0.0], 90.0),
            ([1.0, 1.0, 0.0], 45.0),
            ([-1.0, 1.0, 0.0], 45.0),
            ([1.0, 0.0, math.tan(math.radians(30))], 30.0),
        ]
        for t, expected in cases:
            _, err_t = relative_pose_error(self.I3, torch.tensor([t], dtype=f64), self.I3, self.T)
            torch.testing.assert_close(err_t, torch.tensor([expected], dtype=f64))
        err_R, _ = relative_pose_error(_rot_z(-170), self.T, _rot_z(10), self.T)
        torch.testing.assert_close(err_R, torch.tensor([180.0], dtype=f64))

    @pytest.mark.parametrize("dtype", [torch.float32, f64])
    def test_matches_loftr_formula(self, geo: SimpleNamespace, dtype: torch.dtype) -> None:
        rng = np.random.default_rng(0)
        R = np.stack([geo.random_rotation(rng, 40) for _ in range(5)])
        R_gt = np.stack([geo.random_rotation(rng, 40) for _ in range(5)])
        t, t_gt = rng.normal(size=(5, 3)), rng.normal(size=(5, 3))
        err_R, err_t = relative_pose_error(
            *(torch.from_numpy(a).to(dtype) for a in (R, t, R_gt, t_gt))
        )
        assert err_R.shape == (5,) and err_t.shape == (5,) and err_R.dtype == dtype
        expected = np.array([_loftr_errors(*a) for a in zip(R, t, R_gt, t_gt, strict=True)])
        np.testing.assert_allclose(err_R.double().numpy(), expected[:, 0], atol=1e-4)
        np.testing.assert_allclose(err_t.double().numpy(), expected[:, 1], atol=1e-4)

    def test_identity_float32_is_zero(self) -> None:
        # float32 rotations are orthonormal to ~1e-7, which arccos near 1 turns into ~0.1 deg;
        # the clip keeps it finite when rounding pushes the trace above 3.
        R = torch.linalg.matrix_exp(skew(torch.tensor([[0.3, 0.2, -0.1]]))).expand(64, 3, 3)
        t = self.T.float().expand(64, 3)
        err_R, _ = relative_pose_error(R, t, R.clone(), t)
        assert torch.isfinite(err_R).all() and err_R.max() < 0.5
        R64 = torch.linalg.matrix_exp(skew(torch.tensor([[0.3, 0.2, -0.1]], dtype=f64)))
        err_R, _ = relative_pose_error(R64, self.T, R64.clone(), self.T)
        assert err_R.max() < 1e-5

    def test_degenerate_translation(self) -> None:
        zero = torch.zeros(1, 3, dtype=f64)
        _, err_t = relative_pose_error(self.I3, zero, self.I3, self.T)
        assert torch.isinf(err_t).all()
        _, err_t = relative_pose_error(self.I3, self.T, self.I3, zero)
        assert torch.isinf(err_t).all()
        _, err_t = relative_pose_error(self.I3, self.T, self.I3, zero, ignore_gt_t_thr=1e-3)
        torch.testing.assert_close(err_t, torch.zeros(1, dtype=f64))

    def test_bad_shape(self) -> None:
        with pytest.raises(ValueError, match="t_gt: expected shape"):
            relative_pose_error(self.I3, self.T, self.I3, torch.zeros(2, 3, dtype=f64))
        with pytest.raises(ValueError, match="R: expected shape"):
            relative_pose_error(torch.eye(3), self.T, self.I3, self.T)


class TestPoseFromFundamental:
    def test_recovers_gt_from_pixel_F(self, geo: SimpleNamespace) -> None:
        scenes = [geo.make_scene(s, 40) for s in range(3)]
        K0, K1 = geo.stack(scenes, "K0"), geo.stack(scenes, "K1")
        x0, x1 = geo.stack(scenes, "x0"), geo.stack(scenes, "x1")
        torch.testing.assert_close(normalize_keypoints(x0, K0), geo.stack(scenes, "x0n"))
        R, t = pose_from_fundamental(geo.stack(scenes, "F"), K0, K1, x0, x1)
        torch.testing.assert_close(R, geo.stack(scenes, "R"), atol=1e-9, rtol=0)
        torch.testing.assert_close(t, geo.stack(scenes, "t"), atol=1e-9, rtol=0)
