"""The estimator slot: result contract, accuracy, failures, registry, protocol parameters."""

from __future__ import annotations

import cv2
import numpy as np
import pytest
import torch

import twoview.estimators.opencv as cv_est
from twoview.data import SyntheticTwoView, collate_pairs
from twoview.estimators import (
    EstimatorResult,
    IHLSEstimator,
    LearnedEstimator,
    available_estimators,
    build,
)
from twoview.geometry import relative_pose_error
from twoview.models import (
    INIT_CHANNELS,
    REF_CHANNELS,
    GeometryHead,
    GuidedStart,
    IHLSSolver,
    WeightNet,
)

CLASSIC = ("ransac", "magsac", "magsac_px", "lsq", "ihls")
ROBUST = ("ransac", "magsac", "magsac_px", "ihls")


def pose_err(res: EstimatorResult, pair: dict) -> float:
    if not res.success:
        return float("inf")
    err_R, err_t = relative_pose_error(
        torch.from_numpy(res.R)[None], torch.from_numpy(res.t)[None],
        torch.from_numpy(pair["R"])[None], torch.from_numpy(pair["t"])[None],
    )
    return max(float(err_R[0]), float(err_t[0]))


def _pairs(outliers: tuple[float, float], n: int = 4) -> list[dict]:
    ds = SyntheticTwoView("synthetic_easy", seed=0, num_pairs=n, outlier_ratio=outliers,
                          noise_px=(0.02, 0.05), num_matches=(256, 384))
    return [ds.generate(i) for i in range(n)]


@pytest.fixture(scope="module")
def clean_pairs() -> list[dict]:
    return _pairs((0.0, 0.0))


@pytest.fixture(scope="module")
def easy_pairs() -> list[dict]:
    return _pairs((0.1, 0.2))


@pytest.fixture(scope="module")
def hard_pair() -> dict:
    """A 64 %-outlier pair on which least squares fails (about 43 degrees)."""
    ds = SyntheticTwoView("synthetic_hard", seed=0, num_pairs=3, num_matches=(384, 512))
    return ds.generate(2)


def _call(est, p: dict) -> EstimatorResult:
    return est(p["x0"], p["x1"], p["K0"], p["K1"], p["tau"])


# ----------------------------------------------------------------------------- registry
def test_registry_lists_every_estimator():
    assert set(available_estimators()) == {*CLASSIC, "poselib", "superansac", "learned", "dfe",
                                           "gradransac"}


def test_build_unknown_name_lists_valid_names():
    with pytest.raises(ValueError) as info:
        build("ransack")
    msg = str(info.value)
    assert "\n" not in msg and "ransack" in msg
    assert all(name in msg for name in available_estimators())


def test_build_overrides_pass_through():
    est = build("ransac", threshold_px=1.0, prob=0.999)
    assert (est.threshold_px, est.prob) == (1.0, 0.999)
    ihls = build("ihls", init="gnc", eps=1e-5, eps_schedule=[1e-2, 1e-4, 1e-6])
    assert isinstance(ihls, IHLSEstimator)
    assert ihls.stages() == [1e-2, 1e-4, 1e-5]
    assert build("ihls").stages() == [1e-6]
    assert build("magsac_px", threshold_px=2.0).threshold_px == 2.0
    with pytest.raises(TypeError):
        build("lsq", threshold_px=1.0)
    with pytest.raises(ValueError, match="init"):
        build("ihls", init="ransac")


def test_build_learned_needs_ckpt_or_head(tmp_path):
    with pytest.raises(ValueError, match="ckpt"):
        build("learned")
    missing = tmp_path / "nope.ckpt"
    with pytest.raises(FileNotFoundError, match="nope.ckpt"):
        build("learned", ckpt=str(missing))
    with pytest.raises(FileNotFoundError, match="nope.ckpt"):
        LearnedEstimator(ckpt=missing)


# ----------------------------------------------------------------------------- contract
def _check_contract(res: EstimatorResult, n: int) -> None:
    assert res.success, res.info
    assert res.R.shape == (3, 3) and res.R.dtype == np.float64
    np.testing.assert_allclose(res.R @ res.R.T, np.eye(3), atol=1e-9)
    assert np.linalg.det(res.R) == pytest.approx(1.0, abs=1e-9)
    assert res.t.shape == (3,) and np.linalg.norm(res.t) == pytest.approx(1.0, abs=1e-9)
    for M in (res.F, res.E):
        assert M is None or (M.shape == (3, 3) and np.isfinite(M).all())
    assert res.inliers is None or res.inliers.shape == (n,)
    assert res.time_s > 0 and isinstance(res.info, dict)


@pytest.mark.parametrize("name", CLASSIC)
def test_contract_and_accuracy_clean(name, clean_pairs):
    # ransac at LoFTR's 0.5 px: its default 2 px (chosen on noisy pairs) is too loose a
    # consensus for these near-noise-free pairs, with no refit after the minimal sample
    est = build(name, **({"threshold_px": 0.5} if name == "ransac" else {}))
    errs = []
    for p in clean_pairs:
        res = _call(est, p)
        _check_contract(res, p["x0"].shape[0])
        errs.append(pose_err(res, p))
    # The LoFTR RANSAC protocol (no refit) is the least accurate on near-noise-free pairs.
    assert max(errs) < 1.0, errs


@pytest.mark.parametrize("name", ROBUST)
def test_accuracy_with_outliers(name, easy_pairs):
    est = build(name)
    errs = [pose_err(_call(est, p), p) for p in easy_pairs]
    assert np.median(errs) < 1.0 and max(errs) < 2.0, errs


def test_lsq_fails_with_outliers_and_ihls_does_not(hard_pair):
    err_lsq = pose_err(_call(build("lsq"), hard_pair), hard_pair)
    res = _call(build("ihls"), hard_pair)
    err_ihls = pose_err(res, hard_pair)
    assert err_ihls < 2.0 < 10.0 < err_lsq, (err_ihls, err_lsq)
    # The IRLS weights separate the inliers from the outliers.
    w = res.inliers
    assert w.dtype == np.float64 and ((w > 0) & (w <= 1)).all()
    inl = hard_pair["is_inlier"]
    assert np.median(w[inl]) > 10 * np.median(w[~inl])
    assert res.info["init_used"] == "magsac" and res.info["iterations"] > 0


@pytest.mark.parametrize("init", ["lsq", "gnc"])
def test_ihls_other_inits_run(init, easy_pairs):
    res = _call(build("ihls", init=init), easy_pairs[0])
    _check_contract(res, easy_pairs[0]["x0"].shape[0])
    assert res.info["init_used"] == "lsq"


@pytest.mark.parametrize("name", ["ransac", "ihls"])
def test_numpy_and_torch_inputs_agree(name):
    item = SyntheticTwoView("synthetic_easy", seed=0, num_pairs=1, num_matches=(200, 300))[0]
    m = item["mask"]
    args_t = (item["x0"][m], item["x1"][m], item["K0"], item["K1"])
    args_np = tuple(a.numpy() for a in args_t)
    est = build(name)
    r_t, r_np = est(*args_t), est(*args_np)
    assert r_t.success and r_np.success
    np.testing.assert_array_equal(r_t.R, r_np.R)
    np.testing.assert_array_equal(r_t.t, r_np.t)


def test_estimate_batch_drops_padding(easy_pairs):
    ds = SyntheticTwoView("synthetic_easy", seed=0, num_pairs=2, num_matches=(100, 300))
    batch = collate_pairs([ds[0], ds[1]])
    est = build("magsac_px")
    out = est.estimate_batch(batch)
    assert len(out) == 2
    for i, res in enumerate(out):
        n = int(batch["mask"][i].sum())
        _check_contract(res, n)
        single = est(batch["x0"][i][:n], batch["x1"][i][:n], batch["K0"][i], batch["K1"][i])
        np.testing.assert_allclose(res.R, single.R)


# ----------------------------------------------------------------------------- failures
@pytest.mark.parametrize("name", CLASSIC)
def test_too_few_matches_is_a_failure(name, clean_pairs):
    p = clean_pairs[0]
    res = build(name)(p["x0"][:3], p["x1"][:3], p["K0"], p["K1"])
    assert not res.success and res.R is None and res.t is None
    assert res.info["kind"] == "too_few_matches" and res.time_s >= 0


@pytest.mark.parametrize("name", CLASSIC)
def test_non_finite_input_is_a_failure(name, clean_pairs):
    p = clean_pairs[0]
    x0 = p["x0"].copy()
    x0[5] = np.nan
    res = build(name)(x0, p["x1"], p["K0"], p["K1"])
    assert not res.success and res.info["kind"] == "non_finite_input"


def test_degenerate_input_cv2_error_is_a_failure():
    # Every keypoint matching one point: OpenCV's solvePoly assertion (cv2.error).
    K = np.array([[500.0, 0, 320], [0, 500, 240], [0, 0, 1]])
    k0, k1 = np.tile([[0.1, 0.2]], (50, 1)), np.tile([[0.3, 0.2]], (50, 1))
    x0, x1 = k0 * 500 + [320, 240], k1 * 500 + [320, 240]
    with pytest.raises(cv2.error):
        cv2.findEssentialMat(k0, k1, np.eye(3), method=cv2.RANSAC, threshold=1e-3)
    res = build("ransac")(x0, x1, K, K)
    assert not res.success and res.info["kind"] == "cv2.error"
    # No estimator raises on it; the OpenCV ones report a failure.
    results = {name: build(name)(x0, x1, K, K) for name in CLASSIC}
    assert not any(results[name].success for name in ("ransac", "magsac", "magsac_px"))


def test_raised_errors_become_failures(monkeypatch, clean_pairs):
    p = clean_pairs[0]

    def boom(*args, **kwargs):
        raise cv2.error("synthetic failure")

    monkeypatch.setattr(cv_est.cv2, "findEssentialMat", boom)
    res = build("magsac_px")(p["x0"], p["x1"], p["K0"], p["K1"])
    assert not res.success and res.info["kind"] == "cv2.error"

    def singular(*args, **kwargs):
        raise np.linalg.LinAlgError("singular")

    est = build("ihls")
    monkeypatch.setattr(est, "_estimate", singular)
    res = est(p["x0"], p["x1"], p["K0"], p["K1"])
    assert not res.success and res.info["kind"] == "LinAlgError"


def test_malformed_shapes_raise():
    with pytest.raises(ValueError, match="x1"):
        build("lsq")(np.zeros((10, 2)), np.zeros((9, 2)), np.eye(3), np.eye(3))
    with pytest.raises(ValueError, match="K0"):
        build("lsq")(np.zeros((10, 2)), np.zeros((10, 2)), np.eye(4), np.eye(3))


# ----------------------------------------------------------------------------- protocol
def test_ransac_uses_the_loftr_protocol(monkeypatch, clean_pairs):
    p = clean_pairs[0]
    K0, K1 = p["K0"], p["K1"]
    calls = {}
    real = cv2.findEssentialMat

    def spy(*args, **kwargs):
        calls["args"], calls["kwargs"] = args, kwargs
        return real(*args, **kwargs)

    monkeypatch.setattr(cv_est.cv2, "findEssentialMat", spy)
    assert build("ransac").threshold_px == 2.0  # the validation choice, conf/estimator
    est = build("ransac", threshold_px=0.5)
    res = est(p["x0"], p["x1"], K0, K1)
    assert res.success
    focal = np.mean([K0[0, 0], K0[1, 1], K1[0, 0], K1[1, 1]])
    k0, k1, cam = calls["args"]
    np.testing.assert_allclose(k0, (p["x0"] - K0[:2, 2]) / np.diag(K0)[:2])
    np.testing.assert_allclose(k1, (p["x1"] - K1[:2, 2]) / np.diag(K1)[:2])
    np.testing.assert_array_equal(cam, np.eye(3))
    kw = calls["kwargs"]
    assert kw["threshold"] == pytest.approx(0.5 / focal, rel=1e-12)
    assert kw["prob"] == 0.99999 and kw["method"] == cv2.RANSAC
    assert res.info["threshold"] == pytest.approx(0.5 / focal, rel=1e-12)
    assert build("magsac").threshold(K0, K1) == pytest.approx(5.0 / focal)


def test_opencv_results_are_deterministic(easy_pairs):
    p = easy_pairs[1]
    for name in ("ransac", "magsac", "magsac_px"):
        est = build(name)
        np.testing.assert_array_equal(_call(est, p).E, _call(est, p).E)


# ----------------------------------------------------------------------------- learned
def _tiny_head() -> GeometryHead:
    torch.manual_seed(0)
    return GeometryHead(
        WeightNet(INIT_CHANNELS, (8,)), WeightNet(REF_CHANNELS, (8,)),
        IHLSSolver(max_iters=10), iterations=1,
    )


def test_learned_batched_and_per_pair():
    head = _tiny_head()
    est = build("learned", head=head)
    assert isinstance(est, LearnedEstimator)
    head.train()
    ds = SyntheticTwoView("synthetic_easy", seed=0, num_pairs=2, num_matches=(64, 128))
    batch = collate_pairs([ds[0], ds[1]])
    out = est.estimate_batch(batch)
    assert head.training  # the train/eval flag is restored
    assert len(out) == 2
    for i, res in enumerate(out):
        n = int(batch["mask"][i].sum())
        _check_contract(res, n)
        assert "converged" in res.info
        m = batch["mask"][i]
        single = est(batch["x0"][i][m], batch["x1"][i][m], batch["K0"][i], batch["K1"][i],
                     batch["tau"][i][m])
        _check_contract(single, n)
        np.testing.assert_allclose(single.F, res.F, atol=1e-6)
        np.testing.assert_allclose(single.inliers, res.inliers, atol=1e-6)
    with pytest.raises(ValueError, match="tau"):
        est(batch["x0"][0], batch["x1"][0], batch["K0"][0], batch["K1"][0])


def _guided_head() -> GeometryHead:
    torch.manual_seed(0)
    return GeometryHead(
        WeightNet(INIT_CHANNELS, (16,)), WeightNet(REF_CHANNELS, (16,)),
        IHLSSolver(max_iters=200), iterations=1,
        start=GuidedStart(eval_num_hypotheses=64, score_points=96),
    )


def test_learned_batches_equal_one_at_a_time():
    """A batch (chunked, padded, reordered by size) gives each pair its one-at-a-time pose.

    The weight nets run in float32 and their context normalisation sums over the chunk's
    (zero-padded) length, so gamma agrees to float32 rounding, not bit for bit; the poses
    then agree far below 1e-6 degrees on well-posed pairs.
    """
    est = build("learned", head=_guided_head(), start="head", schedule=["ihls", "pose"])
    est.chunk_pairs = 2  # several chunks of different lengths
    ds = SyntheticTwoView("synthetic_easy", seed=0, num_pairs=5, num_matches=(64, 160))
    items = [ds[i] for i in range(5)]
    batched = est.estimate_batch(collate_pairs(items))
    for item, res in zip(items, batched, strict=True):
        single = est.estimate_batch(collate_pairs([item]))[0]
        assert res.success and single.success
        np.testing.assert_allclose(res.inliers, single.inliers, atol=1e-6)
        # angles by the chord (arccos of a trace loses half the digits near 0)
        rot = 2 * np.degrees(np.arcsin(np.linalg.norm(res.R - single.R) / (2 * np.sqrt(2))))
        trans = 2 * np.degrees(np.arcsin(np.linalg.norm(res.t - single.t) / 2))
        assert max(rot, trans) < 1e-6
    assert all(r.time_s == batched[0].time_s for r in batched)  # batch time / batch size


def test_learned_pose_steps_polish_the_start():
    """A pose step moves the start's pose; an empty schedule keeps it."""
    head = _tiny_head()
    ds = SyntheticTwoView("synthetic_easy", seed=0, num_pairs=2, num_matches=(64, 128))
    batch = collate_pairs([ds[0], ds[1]])
    plain = build("learned", head=head, schedule=[]).estimate_batch(batch)
    polished = build("learned", head=head, schedule=["pose"]).estimate_batch(batch)
    for a, b in zip(plain, polished, strict=True):
        assert not np.allclose(a.R, b.R)
        np.testing.assert_allclose(b.R @ b.R.T, np.eye(3), atol=1e-10)
