"""The learned estimator's test-time start: start="poselib" and polish_from."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from twoview.data import SyntheticTwoView, collate_pairs
from twoview.estimators import build
from twoview.geometry import relative_pose_error
from twoview.geometry.poselib_bridge import relative_pose
from twoview.models import INIT_CHANNELS, REF_CHANNELS, GeometryHead, IHLSSolver, WeightNet


def _head() -> GeometryHead:
    torch.manual_seed(0)
    return GeometryHead(WeightNet(INIT_CHANNELS, (16,)), WeightNet(REF_CHANNELS, (16,)),
                        IHLSSolver(max_iters=50), iterations=1)


@pytest.fixture(scope="module")
def batch() -> dict:
    ds = SyntheticTwoView("synthetic_easy", seed=0, num_pairs=3, num_matches=(96, 160))
    return collate_pairs([ds[i] for i in range(3)])


def _errors(results: list, batch: dict) -> np.ndarray:
    T = batch["T_0to1"].double()
    R = torch.as_tensor(np.stack([r.R for r in results]))
    t = torch.as_tensor(np.stack([r.t for r in results]))
    eR, et = relative_pose_error(R, t, T[:, :3, :3], T[:, :3, 3])
    return torch.maximum(eR, et).numpy()


def test_poselib_start_without_polish_returns_poselibs_pose(batch: dict) -> None:
    head = _head()
    est = build("learned", head=head, start="poselib", polish_from="start",
                polish_iterations=0, start_threshold_px=2.0, start_max_iterations=500)
    assert est.start_module is not None and head.init is None
    results = est.estimate_batch(batch)
    with torch.no_grad():
        gamma = head(batch["x0"].double(), batch["x1"].double(), batch["tau"].float(),
                     batch["mask"], batch["K0"].double(),
                     batch["K1"].double())["weights"][0]
    for i, res in enumerate(results):
        m = batch["mask"][i].numpy()
        idx = np.flatnonzero(m)
        order = idx[np.argsort(-gamma[i].numpy()[idx], kind="stable")]
        R, t, _, _ = relative_pose(batch["x0"][i].double().numpy()[order],
                                   batch["x1"][i].double().numpy()[order],
                                   batch["K0"][i].double().numpy(),
                                   batch["K1"][i].double().numpy(),
                                   est.start_module.ransac_options(),
                                   est.start_module.refine_iterations)
        np.testing.assert_allclose(res.R, R, atol=1e-8)
        np.testing.assert_allclose(res.t, t / np.linalg.norm(t), atol=1e-8)


def test_poselib_start_beats_an_untrained_heads_own_start(batch: dict) -> None:
    """An untrained head's weights are uninformative; PoseLib's search still finds the pose."""
    own = build("learned", head=_head()).estimate_batch(batch)
    started = build("learned", head=_head(), start="poselib",
                    polish_from="start").estimate_batch(batch)
    e_own, e_start = _errors(own, batch), _errors(started, batch)
    assert (e_start < 2.0).all()
    assert e_start.mean() < e_own.mean()


@pytest.mark.parametrize("kwargs", [dict(start="ransac"), dict(polish_from="first"),
                                    dict(start="poselib", start_threshold_px=0.0),
                                    dict(start="poselib", start_max_iterations=0),
                                    dict(start="poselib", start_min_weight=1.0)])
def test_bad_start_settings(kwargs: dict) -> None:
    with pytest.raises(ValueError):
        build("learned", head=_head(), **kwargs)


def test_start_min_weight_reaches_the_start_and_the_settings(batch: dict) -> None:
    """A min_weight that no gamma_0 passes leaves the 32 best candidates: the start still
    finds the pose, and the setting is reported."""
    est = build("learned", head=_head(), start="poselib", polish_from="start",
                start_min_weight=0.999)
    assert est.start_module.min_weight == 0.999
    assert est.settings()["start_min_weight"] == 0.999
    assert (_errors(est.estimate_batch(batch), batch) < 5.0).all()


def test_polish_from_start_skips_the_unread_last_solve(batch: dict) -> None:
    """polish_from="start" reads F_0 and gamma_M only, so the head runs without its last
    IHLS solve and the poses equal those of the full unroll."""
    head = _head()
    calls = []
    solver_forward = head.solver.forward
    head.solver.forward = lambda *a, **k: calls.append(1) or solver_forward(*a, **k)
    est = build("learned", head=head, start="poselib", polish_from="start", eval_iterations=2)
    fast = est.estimate_batch(batch)
    assert len(calls) == 1  # one chunk, M = 2 steps, the last one not solved
    head.solver.forward = solver_forward
    with torch.no_grad():
        full = head.eval()(batch["x0"].double(), batch["x1"].double(), batch["tau"].float(),
                           batch["mask"], batch["K0"].double(), batch["K1"].double(),
                           start=est.start_module)
    for i, res in enumerate(fast):
        np.testing.assert_allclose(res.inliers, full["weights"][-1][i][batch["mask"][i]].numpy(),
                                   atol=1e-6)


def test_reweight_pass_polishes_again_with_g_refs_weights_of_the_polished_pose(batch):
    """One pass: g_ref's weights from the residuals of the polished pose (no IHLS solve),
    then the polish from that pose with them; the result's inliers are those weights."""
    from twoview.geometry import skew, weighted_pose_from_essential

    kw = dict(start="poselib", polish_from="start", eval_iterations=1)
    once = build("learned", head=_head(), **kw).estimate_batch(batch)
    head = _head()
    calls = []
    solver_forward = head.solver.forward
    head.solver.forward = lambda *a, **k: calls.append(1) or solver_forward(*a, **k)
    est = build("learned", head=head, reweight_passes=1, **kw)
    assert est.settings()["reweight_passes"] == 1
    twice = est.estimate_batch(batch)
    assert calls == []  # M = 1 with polish_from="start" and the pass: no solve at all
    f64 = torch.float64
    x0, x1 = batch["x0"].to(f64), batch["x1"].to(f64)
    K0, K1, mask = batch["K0"].to(f64), batch["K1"].to(f64), batch["mask"].bool()
    R = torch.as_tensor(np.stack([r.R for r in once]))
    t = torch.as_tensor(np.stack([r.t for r in once]))
    E = skew(t) @ R
    F = torch.linalg.inv(K1).mT @ E @ torch.linalg.inv(K0)
    with torch.no_grad():
        w = head.eval()(x0, x1, batch["tau"].float(), mask, K0, K1, start=F,
                        steps=1)["weights"][-1].to(f64)
    R2, t2 = weighted_pose_from_essential(E, x0, x1, K0, K1, w, mask, vote_threshold=0.5,
                                          polish_iterations=10, polish_kernel_px=1.0)
    for i, res in enumerate(twice):
        np.testing.assert_allclose(res.R, R2[i].numpy(), atol=1e-9)
        np.testing.assert_allclose(res.t, t2[i].numpy(), atol=1e-9)
        np.testing.assert_allclose(res.inliers, w[i][mask[i]].numpy(), atol=1e-12)
    assert not np.allclose(np.stack([r.R for r in twice]), R.numpy(), atol=1e-9)
    with pytest.raises(ValueError, match="reweight_passes"):
        build("learned", head=_head(), reweight_passes=-1)
