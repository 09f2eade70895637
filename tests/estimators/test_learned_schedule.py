"""The learned estimator's test-time path: one start, one schedule of (re-weight, fit) steps."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from twoview.data import SyntheticTwoView, collate_pairs
from twoview.estimators import build
from twoview.estimators.heads import pose_of_estimate
from twoview.geometry import fundamental_from_essential, refine_pose, skew
from twoview.geometry.poselib_bridge import relative_pose
from twoview.models import (
    INIT_CHANNELS,
    REF_CHANNELS,
    EightPointStart,
    GeometryHead,
    IHLSSolver,
    PoseLibStart,
    WeightNet,
)


def _head(iterations: int = 1, start=None) -> GeometryHead:
    torch.manual_seed(0)
    return GeometryHead(WeightNet(INIT_CHANNELS, (16,)), WeightNet(REF_CHANNELS, (16,)),
                        IHLSSolver(max_iters=50), iterations=iterations, start=start)


@pytest.fixture(scope="module")
def batch() -> dict:
    ds = SyntheticTwoView("synthetic_easy", seed=0, num_pairs=3, num_matches=(96, 160))
    return collate_pairs([ds[i] for i in range(3)])


def _f64(batch: dict) -> tuple:
    f64 = torch.float64
    return (batch["x0"].to(f64), batch["x1"].to(f64), batch["tau"].float(),
            batch["mask"].bool(), batch["K0"].to(f64), batch["K1"].to(f64))


def _unit(M: np.ndarray) -> np.ndarray:
    M = M / np.linalg.norm(M)
    return M * np.sign(M.flat[np.abs(M).argmax()])


def test_an_empty_schedule_returns_poselibs_pose_in_gamma0_order(batch: dict) -> None:
    head = _head()
    est = build("learned", head=head, start="poselib", schedule=[])
    results = est.estimate_batch(batch)
    x0, x1, tau, mask, K0, K1 = _f64(batch)
    with torch.no_grad():
        gamma = head.eval().start_weights(head.prepare(x0, x1, tau, mask, K0, K1))
    opts = est.start_module
    for i, res in enumerate(results):
        idx = np.flatnonzero(mask[i].numpy())
        order = idx[np.argsort(-gamma[i].numpy()[idx], kind="stable")]
        keep = max(int((gamma[i].numpy()[order] > opts.min_weight).sum()),
                   min(opts.min_candidates, order.size))
        order = order[:keep]
        R, t, _, _ = relative_pose(x0[i].numpy()[order], x1[i].numpy()[order], K0[i].numpy(),
                                   K1[i].numpy(), opts.ransac_options(), opts.refine_iterations)
        np.testing.assert_allclose(res.R, R, atol=1e-8)
        np.testing.assert_allclose(res.t, t / np.linalg.norm(t), atol=1e-8)


def test_g_init_and_the_start_run_once_per_pair(batch: dict) -> None:
    head = _head()
    calls = {"g_init": 0, "start": 0, "g_ref": 0}

    def count(name):
        def hook(*_):
            calls[name] += 1
        return hook

    head.g_init.register_forward_hook(count("g_init"))
    head.g_ref.register_forward_hook(count("g_ref"))
    start = PoseLibStart()
    start.register_forward_hook(count("start"))
    est = build("learned", head=head, start=start, schedule=["ihls", "pose", "pose", "ihls"])
    est.chunk_pairs = 8  # the 3 pairs in one chunk: one call of each per chunk
    est.estimate_batch(batch)
    assert calls == {"g_init": 1, "start": 1, "g_ref": 4}


@pytest.mark.parametrize("schedule", [["pose", "pose"], ["pose", "ihls"], ["ihls"], []])
def test_f_e_and_inliers_belong_to_the_returned_pose(batch: dict, schedule: list) -> None:
    results = build("learned", head=_head(), schedule=schedule).estimate_batch(batch)
    for i, res in enumerate(results):
        assert res.success
        E = skew(torch.as_tensor(res.t)[None]) @ torch.as_tensor(res.R)[None]
        F = fundamental_from_essential(E, batch["K0"][i:i + 1].double(),
                                       batch["K1"][i:i + 1].double())
        np.testing.assert_allclose(_unit(res.E), _unit(E[0].numpy()), atol=1e-10)
        np.testing.assert_allclose(_unit(res.F), _unit(F[0].numpy()), atol=1e-10)
        assert res.inliers.shape == (int(batch["mask"][i].sum()),)


def test_the_schedule_is_the_composition_of_the_heads_parts(batch: dict) -> None:
    """[ihls, pose]: g_ref from F_0's residuals, IHLS, the vote pose of that F, g_ref again
    from it, the polish; the inliers are the last weights."""
    head = _head()
    results = build("learned", head=head, start="eight_point",
                    schedule=["ihls", "pose"]).estimate_batch(batch)
    x0, x1, tau, mask, K0, K1 = _f64(batch)
    with torch.no_grad():
        head.eval()
        frame = head.prepare(x0, x1, tau, mask, K0, K1)
        g0 = head.start_weights(frame)
        Fc0 = EightPointStart()(frame, g0).Fc
        g1 = head.reweight(frame, head.to_pixels(frame, Fc0), g0)
        Fc1, _ = head.fit(frame, g1)
        F1 = head.to_pixels(frame, Fc1)
        g2 = head.reweight(frame, F1, g1)
        R, t, _ = pose_of_estimate(F1, g2, x0, x1, mask, K0, K1, 0.5)
        R, t, _ = refine_pose(R, t, x0, x1, K0, K1, g2, iterations=10, kernel_px=1.0)
    for i, res in enumerate(results):
        np.testing.assert_allclose(res.R, R[i].numpy(), atol=1e-8)
        np.testing.assert_allclose(res.t, t[i].numpy(), atol=1e-8)
        np.testing.assert_allclose(res.inliers, g2[i][mask[i]].numpy(), atol=1e-10)


def test_the_papers_pipeline_is_the_training_loop(batch: dict) -> None:
    """start=eight_point with [ihls] * M is the head's forward (M = iterations), posed by the
    weighted vote of F_M."""
    head = _head(iterations=2, start=EightPointStart())
    results = build("learned", head=head, start="head",
                    schedule=["ihls", "ihls"]).estimate_batch(batch)
    x0, x1, tau, mask, K0, K1 = _f64(batch)
    with torch.no_grad():
        out = head.eval()(x0, x1, tau, mask, K0, K1)
    R, t, _ = pose_of_estimate(out["F"][-1], out["weights"][-1], x0, x1, mask, K0, K1, 0.5)
    for i, res in enumerate(results):
        np.testing.assert_allclose(res.R, R[i].numpy(), atol=1e-7)
        np.testing.assert_allclose(res.inliers, out["weights"][-1][i][mask[i]].numpy(),
                                   atol=1e-7)


def test_the_estimator_leaves_the_head_as_it_was(batch: dict) -> None:
    head = _head()
    head.train()
    before = {k: v.clone() for k, v in head.state_dict().items()}
    start_before = head.start
    est = build("learned", head=head, start="poselib")
    est.estimate_batch(batch)
    assert head.training and head.start is start_before
    assert isinstance(head.start, EightPointStart) and isinstance(est.start_module, PoseLibStart)
    for k, v in head.state_dict().items():
        assert torch.equal(v, before[k]), k


@pytest.mark.parametrize("kwargs, match", [
    (dict(start="ransac"), "start must be 'head' or one of"),
    (dict(schedule=["ihls", "lm"]), "schedule must be a list of ihls / pose"),
    (dict(schedule="pose"), "schedule must be a list"),
    (dict(polish_iterations=0), "polish_iterations must be >= 1"),
    (dict(polish_kernel_px=0.0), "polish_kernel_px must be > 0"),
    (dict(inlier_threshold=1.0), r"inlier_threshold must lie in \[0, 1\)"),
    (dict(guard_px=0.0), "guard_px must be > 0 or None"),
])
def test_bad_knobs_are_one_line_errors(kwargs: dict, match: str) -> None:
    with pytest.raises(ValueError, match=match) as err:
        build("learned", head=_head(), **kwargs)
    assert "\n" not in str(err.value)


def test_the_learned_estimator_needs_a_geometry_head() -> None:
    with pytest.raises(ValueError, match="needs a GeometryHead"):
        build("learned", head=torch.nn.Linear(2, 2))
    with pytest.raises(ValueError, match="exactly one of"):
        build("learned")


def test_settings_report_the_knobs_of_the_pipeline_that_runs() -> None:
    est = build("learned", head=_head(), start="guided", schedule=["ihls", "pose"])
    assert est.settings() == {"start": "guided", "schedule": ["ihls", "pose"],
                              "polish_iterations": 10, "guard_px": 2.0}
    assert build("learned", head=_head(), start=PoseLibStart(threshold_px=3.0)
                 ).settings()["start"] == "PoseLibStart"


def test_pose_of_estimate_recovers_the_gt_and_flags_a_non_finite_f() -> None:
    ds = SyntheticTwoView("synthetic_easy", seed=0, num_pairs=2, num_matches=(96, 160))
    b = collate_pairs([ds[i] for i in range(2)])
    from twoview.geometry import relative_pose_error

    mask = torch.ones(b["x0_gt"].shape[:2], dtype=torch.bool)
    w = torch.ones(mask.shape, dtype=torch.float64)
    F = b["F_gt"].double().clone()
    F[1, 0, 0] = float("nan")
    R, t, finite = pose_of_estimate(F, w, b["x0_gt"], b["x1_gt"], mask, b["K0"], b["K1"], 0.5)
    T = b["T_0to1"].double()
    err_R, err_t = relative_pose_error(R, t, T[:, :3, :3], T[:, :3, 3])
    assert finite.tolist() == [True, False]
    assert float(err_R[0]) < 0.05 and float(err_t[0]) < 0.05  # F_gt is float32
    assert bool(torch.isfinite(R).all())  # a flagged pair still gets a finite placeholder


def test_ckpt_reaches_every_plain_learned_estimator_config() -> None:
    """compare=[...] ckpt=PATH: learned and its presets get PATH; a labelled row and the
    other heads' estimators name their own checkpoints."""
    from twoview.runner import with_default_checkpoint

    out = with_default_checkpoint(["learned", "learned_fast", "learned@seed1", "poselib", "dfe"],
                                  {"learned_fast": "other.ckpt"}, "head.ckpt")
    assert out == {"learned": "head.ckpt", "learned_fast": "other.ckpt"}
    assert with_default_checkpoint(["learned"], {}, None) == {}


def _msac(res, K0, K1, x0, x1, mask, px: float) -> float:
    from twoview.geometry import sampson_distance
    R, t = torch.as_tensor(res.R)[None], torch.as_tensor(res.t)[None]
    F = fundamental_from_essential(skew(t) @ R, K0[None], K1[None])
    d2 = sampson_distance(x0[None], x1[None], F, squared=True)[0]
    return float(d2.clamp_max(px ** 2)[mask].sum())


def test_the_guard_keeps_the_better_of_the_start_and_the_learned_pose(batch: dict) -> None:
    """guard_px: per pair, the pose with the lower MSAC cost on all valid matches among the
    start's (schedule []) and the unguarded pipeline's, with an untrained head whose
    weights mislead."""
    ds = SyntheticTwoView("synthetic_hard", seed=1, num_pairs=6, num_matches=(96, 160))
    hard = collate_pairs([ds[i] for i in range(6)])
    head = _head()
    start = build("learned", head=head, schedule=[]).estimate_batch(hard)
    plain = build("learned", head=head, guard_px=None).estimate_batch(hard)
    guarded = build("learned", head=head, guard_px=2.0).estimate_batch(hard)
    x0, x1, _, mask, K0, K1 = _f64(hard)
    picked_start = 0
    for i, (s0, p0, g0) in enumerate(zip(start, plain, guarded)):
        costs = [_msac(r, K0[i], K1[i], x0[i], x1[i], mask[i], 2.0) for r in (s0, p0)]
        expect = s0 if costs[0] < costs[1] else p0
        picked_start += costs[0] < costs[1]
        np.testing.assert_allclose(g0.R, expect.R, atol=1e-12)
        np.testing.assert_allclose(g0.t, expect.t, atol=1e-12)
        assert g0.info["kept_start"] == (costs[0] < costs[1])
        assert _msac(g0, K0[i], K1[i], x0[i], x1[i], mask[i], 2.0) <= min(costs) + 1e-9
    assert picked_start >= 1  # the untrained head loses somewhere: the guard acted


def _keep(batch: dict, pair: int, n: int) -> dict:
    out = {**batch, "mask": batch["mask"].clone()}
    out["mask"][pair] = False
    out["mask"][pair, :n] = True
    return out


def test_a_pair_too_short_for_the_fits_gets_the_starts_pose(batch: dict) -> None:
    head = _head()
    short = _keep(batch, 1, 6)  # pair 1 keeps 6 matches: PoseLib's start runs, the fits can't
    results = build("learned", head=head).estimate_batch(short)
    start = build("learned", head=head, schedule=[], guard_px=None).estimate_batch(short)
    full = build("learned", head=head).estimate_batch(batch)
    assert all(r.success for r in results)
    assert results[1].info["start_only"] and not results[0].info["start_only"]
    np.testing.assert_allclose(results[1].R, start[1].R, atol=1e-12)
    np.testing.assert_allclose(results[1].t, start[1].t, atol=1e-12)
    for i in (0, 2):  # the other pairs of the batch are untouched
        np.testing.assert_allclose(results[i].R, full[i].R, atol=1e-9)
    n = 6
    alone = build("learned", head=head)(short["x0"][1][:n], short["x1"][1][:n],
                                        short["K0"][1], short["K1"][1], short["tau"][1][:n])
    assert alone.success and alone.info["start_only"]
    np.testing.assert_allclose(alone.R, start[1].R, atol=1e-9)


def test_a_pair_with_too_few_matches_fails_with_its_count(batch: dict) -> None:
    results = build("learned", head=_head()).estimate_batch(_keep(batch, 1, 4))
    assert results[0].success and results[2].success and not results[1].success
    assert results[1].info["kind"] == "too_few_matches"
    assert results[1].info["reason"] == "4 < 5 matches"
    paper = build("learned", head=_head(), start="eight_point", schedule=["ihls"])
    result = paper.estimate_batch(_keep(batch, 1, 6))[1]  # no start pose to fall back on
    assert not result.success and result.info["kind"] == "too_few_matches"
    assert result.info["reason"] == "6 < 8 matches and no pose from the start"
