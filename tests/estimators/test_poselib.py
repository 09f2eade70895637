"""estimator=poselib: pose convention, accuracy, failures, determinism, config."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from hydra.utils import instantiate
from omegaconf import OmegaConf

from twoview.data import SyntheticTwoView
from twoview.estimators import EstimatorResult, PoseLibEstimator, available_estimators, build
from twoview.geometry import relative_pose_error
from twoview.geometry.poselib_bridge import pinhole_camera
from twoview.runner import config_dir


def pose_err(res: EstimatorResult, pair: dict) -> float:
    assert res.success, res.info
    err_R, err_t = relative_pose_error(
        torch.from_numpy(res.R)[None], torch.from_numpy(res.t)[None],
        torch.from_numpy(pair["R"])[None], torch.from_numpy(pair["t"])[None],
    )
    return max(float(err_R[0]), float(err_t[0]))


def _pairs(outliers: tuple[float, float], noise: tuple[float, float], n: int = 3,
           matches: tuple[int, int] = (256, 384)) -> list[dict]:
    ds = SyntheticTwoView("val", seed=1, num_pairs=n, outlier_ratio=outliers, noise_px=noise,
                          num_matches=matches)
    return [ds.generate(i) for i in range(n)]


def _call(est: PoseLibEstimator, p: dict) -> EstimatorResult:
    return est(p["x0"], p["x1"], p["K0"], p["K1"])


def test_registered_and_config_builds() -> None:
    assert "poselib" in available_estimators()
    cfg = OmegaConf.load(config_dir() / "estimator" / "poselib.yaml")
    est = instantiate(cfg)
    assert isinstance(est, PoseLibEstimator)
    assert est.threshold_px == cfg.threshold_px and est.seed == 0


def test_noise_free_pairs_give_the_exact_pose_in_our_convention() -> None:
    """X1 = R X0 + t: a wrong convention (R^T, -t) would give degrees, not ~0."""
    for p in _pairs((0.0, 0.0), (0.0, 0.0)):
        res = _call(build("poselib"), p)
        assert pose_err(res, p) < 1e-3
        assert res.inliers.dtype == bool and res.inliers.shape == (len(p["x0"]),)
        assert res.inliers.all()
        # E and F of the result satisfy the epipolar constraint on the pixels
        h0 = np.c_[p["x0"], np.ones(len(p["x0"]))]
        h1 = np.c_[p["x1"], np.ones(len(p["x1"]))]
        assert np.abs(np.einsum("ni,ij,nj->n", h1, res.F, h0)).max() < 1e-6


def test_noisy_pairs_with_outliers_recover_the_pose() -> None:
    """Well-conditioned pairs (about 1000+ matches, 0.3-0.6 px noise, 30-50 % outliers)."""
    for p in _pairs((0.3, 0.5), (0.3, 0.6), matches=(1024, 1536)):
        res = _call(build("poselib", threshold_px=2.0), p)
        assert pose_err(res, p) < 0.5
        inl = p["is_inlier"]
        assert res.inliers[~inl].mean() < 0.2 and res.inliers[inl].mean() > 0.8


def test_deterministic_across_calls() -> None:
    p = _pairs((0.6, 0.6), (1.0, 1.0), n=1)[0]
    a, b = _call(build("poselib"), p), _call(build("poselib"), p)
    np.testing.assert_array_equal(a.R, b.R)
    np.testing.assert_array_equal(a.t, b.t)
    np.testing.assert_array_equal(a.inliers, b.inliers)


@pytest.mark.parametrize("n", [0, 3])
def test_too_few_matches_is_a_failure_not_nan(n: int) -> None:
    p = _pairs((0.0, 0.0), (0.0, 0.0), n=1)[0]
    res = build("poselib")(p["x0"][:n], p["x1"][:n], p["K0"], p["K1"])
    assert not res.success and res.R is None and res.t is None
    assert "matches" in res.info["reason"]


def test_degenerate_input_is_a_failure_not_nan() -> None:
    """50 copies of one match: PoseLib alone returns an arbitrary pose; we report a failure."""
    p = _pairs((0.0, 0.0), (0.0, 0.0), n=1)[0]
    x = np.repeat(p["x0"][:1], 50, axis=0)
    res = build("poselib")(x, x, p["K0"], p["K1"])
    assert not res.success and res.R is None
    assert res.info["kind"] == "failure" and "distinct" in res.info["reason"]


def test_bad_arguments_raise() -> None:
    with pytest.raises(ValueError, match="threshold_px"):
        PoseLibEstimator(threshold_px=0.0)
    with pytest.raises(ValueError, match="success_prob"):
        PoseLibEstimator(success_prob=1.0)
    with pytest.raises(ValueError, match="x1"):
        build("poselib")(np.zeros((8, 2)), np.zeros((7, 2)), np.eye(3), np.eye(3))


def test_pinhole_camera() -> None:
    K = np.array([[500.0, 0, 320.0], [0, 510.0, 240.0], [0, 0, 1]])
    cam = pinhole_camera(K)
    assert cam == {"model": "PINHOLE", "width": 640, "height": 480,
                   "params": [500.0, 510.0, 320.0, 240.0]}
