"""estimator=superansac (pysuperansac 1.0, optional): accuracy on an easy pair, failures,
repeatability, the settings it builds, its config. Skips without the extra."""

from __future__ import annotations

import sys

import numpy as np
import pytest
import torch
from hydra.utils import instantiate
from omegaconf import OmegaConf
from optional_extras import needs_extra

from twoview.data import SyntheticTwoView
from twoview.errors import UsageError
from twoview.estimators import EstimatorResult, SupeRansacEstimator, available_estimators, build
from twoview.estimators.superansac import image_sizes
from twoview.geometry import relative_pose_error
from twoview.runner import config_dir

requires_lib = needs_extra("superansac")


def _pose_err(res: EstimatorResult, pair: dict) -> float:
    assert res.success, res.info
    err_R, err_t = relative_pose_error(
        torch.from_numpy(res.R)[None], torch.from_numpy(res.t)[None],
        torch.from_numpy(pair["R"])[None], torch.from_numpy(pair["t"])[None],
    )
    return max(float(err_R[0]), float(err_t[0]))


def _sampson_px(F: np.ndarray, x0: np.ndarray, x1: np.ndarray) -> np.ndarray:
    """(N,) Sampson distances in pixels of (N, 2) matches to a pixel-frame F (3, 3)."""
    h0, h1 = np.c_[x0, np.ones(len(x0))], np.c_[x1, np.ones(len(x1))]
    Fx0, Ftx1 = h0 @ F.T, h1 @ F
    num = np.einsum("ni,ni->n", h1, Fx0) ** 2
    return np.sqrt(num / (Fx0[:, 0] ** 2 + Fx0[:, 1] ** 2 + Ftx1[:, 0] ** 2 + Ftx1[:, 1] ** 2))


def _easy_pair() -> dict:
    """A well-conditioned pair: 1024 matches, 0.5 px noise, 20-30 % outliers."""
    ds = SyntheticTwoView("val", seed=1, num_pairs=3, outlier_ratio=(0.2, 0.3),
                          noise_px=(0.5, 0.5), num_matches=(1024, 1024))
    return ds.generate(2)


def _call(est: SupeRansacEstimator, p: dict, tau: bool = True) -> EstimatorResult:
    return est(p["x0"], p["x1"], p["K0"], p["K1"], p["tau"] if tau else None)


@requires_lib
def test_registered_and_config_builds() -> None:
    assert "superansac" in available_estimators()
    cfg = OmegaConf.load(config_dir() / "estimator" / "superansac.yaml")
    est = instantiate(cfg)
    assert isinstance(est, SupeRansacEstimator)
    assert est.threshold_px == cfg.threshold_px and est.settings() == {
        "threshold_px": cfg.threshold_px}
    assert (est.min_iterations, est.max_iterations, est.prosac) == (50, 1000, True)


@requires_lib
def test_easy_pair_recovers_the_pose_in_our_convention() -> None:
    """X1 = R X0 + t; the inlier mask is in the given match order (PROSAC sorts them)."""
    p = _easy_pair()
    for _ in range(3):
        res = _call(build("superansac"), p)
        assert _pose_err(res, p) < 1.0
        assert res.info["sampler"] == "PROSAC"
        assert res.inliers.dtype == bool and res.inliers.shape == (len(p["x0"]),)
        inl = p["is_inlier"]
        assert res.inliers[inl].mean() > 0.8 and res.inliers[~inl].mean() < 0.2
        assert np.median(_sampson_px(res.F, p["x0"], p["x1"])[res.inliers]) < 1.0


@requires_lib
def test_without_tau_it_samples_uniformly() -> None:
    """Uniform sampling is the fallback, and a less accurate one with pysuperansac 1.0's
    essential-matrix solver (hence the loose bound)."""
    p = _easy_pair()
    assert _call(build("superansac"), p, tau=False).info["sampler"] == "Uniform"
    res = _call(build("superansac", prosac=False), p)
    assert res.info["sampler"] == "Uniform" and _pose_err(res, p) < 5.0


@requires_lib
def test_repeated_calls_agree() -> None:
    """pysuperansac 1.0 seeds its sampler from std::random_device and has no seed setting, so
    runs are not bit-identical; on a well-conditioned pair they reach the same pose."""
    p = _easy_pair()
    est = build("superansac")
    a, b = _call(est, p), _call(est, p)
    cos = (np.trace(a.R.T @ b.R) - 1.0) / 2.0
    assert np.degrees(np.arccos(np.clip(cos, -1.0, 1.0))) < 0.05
    assert float(a.t @ b.t) > np.cos(np.radians(0.05))


@requires_lib
def test_each_call_gets_fresh_settings() -> None:
    """The library divides the threshold of the settings it is given by the mean focal."""
    import pysuperansac

    p = _easy_pair()
    est = build("superansac", threshold_px=2.0)
    cfg = est.settings_for(True)
    corr = np.ascontiguousarray(np.hstack([p["x0"], p["x1"]]))
    pysuperansac.estimateEssentialMatrix(corr, p["K0"], p["K1"], [640.0, 480.0] * 2, [],
                                         config=cfg)
    assert cfg.inlier_threshold < 0.01  # edited in place: a reused object would shrink again
    assert est.settings_for(True).inlier_threshold == 2.0
    assert _call(est, p).info["threshold_px"] == 2.0 and est.threshold_px == 2.0


@requires_lib
@pytest.mark.parametrize("n", [0, 3, 5])
def test_too_few_matches_is_a_failure_not_nan(n: int) -> None:
    p = _easy_pair()
    res = build("superansac")(p["x0"][:n], p["x1"][:n], p["K0"], p["K1"], p["tau"][:n])
    assert not res.success and res.R is None and res.t is None
    assert res.info["kind"] == "too_few_matches"


@requires_lib
def test_degenerate_input_is_a_failure_not_nan() -> None:
    p = _easy_pair()
    x = np.repeat(p["x0"][:1], 50, axis=0)
    res = build("superansac")(x, x, p["K0"], p["K1"])
    assert not res.success and res.R is None and "distinct" in res.info["reason"]
    # one point in view 0 matched to 50 points in view 1: distinct rows, no epipolar geometry
    res = build("superansac")(x, p["x1"][:50], p["K0"], p["K1"])
    assert not res.success and res.R is None and res.info["kind"] == "failure"


@requires_lib
def test_a_library_exception_fails_that_pair_only(monkeypatch: pytest.MonkeyPatch) -> None:
    import pysuperansac

    def boom(*args: object, **kwargs: object) -> None:
        raise RuntimeError("degenerate minimal sample")

    monkeypatch.setattr(pysuperansac, "estimateEssentialMatrix", boom)
    p = _easy_pair()
    res = _call(build("superansac"), p)
    assert not res.success and res.R is None and res.info["kind"] == "failure"
    assert "pysuperansac: degenerate minimal sample" in res.info["reason"]


def test_image_sizes_bound_the_principal_point_and_the_points() -> None:
    K = np.array([[500.0, 0, 320.0], [0, 500.0, 240.0], [0, 0, 1]])
    x0 = np.array([[10.0, 20.0], [700.0, 100.0]])
    x1 = np.array([[10.0, 20.0], [30.0, 40.0]])
    assert image_sizes(x0, x1, K, K) == [701.0, 480.0, 640.0, 480.0]


@pytest.mark.parametrize("kwargs, match", [
    ({"threshold_px": 0.0}, "threshold_px"), ({"min_iterations": 0}, "min_iterations"),
    ({"min_iterations": 2000}, "max_iterations"), ({"confidence": 1.0}, "confidence"),
])
def test_bad_settings_are_usage_errors(kwargs: dict, match: str) -> None:
    with pytest.raises(UsageError, match=match):
        SupeRansacEstimator(**kwargs)


def test_a_missing_library_names_the_install_command(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setitem(sys.modules, "pysuperansac", None)
    with pytest.raises(UsageError, match=r'pip install -e "\.\[superansac\]"'):
        build("superansac")
