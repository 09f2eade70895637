"""PoseLibStart: the calibrated PROSAC start F_0, ordered by gamma_0."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from test_guided_start import _frame, _inlier_error, _pair_with_second_motion, _start

from twoview.data import SyntheticTwoView, collate_pairs
from twoview.geometry import weighted_eight_point
from twoview.geometry.poselib_bridge import relative_pose
from twoview.models import (
    INIT_CHANNELS,
    REF_CHANNELS,
    GeometryHead,
    IHLSSolver,
    PoseLibStart,
    WeightNet,
)

pytestmark = pytest.mark.usefixtures("one_thread")
f64 = torch.float64
K = torch.tensor([[600.0, 0, 320], [0, 600.0, 240], [0, 0, 1]], dtype=f64)[None]


def _run(start: PoseLibStart, p: dict, gamma: torch.Tensor | None = None):
    c0, c1, T0, T1 = _frame(p)
    g = p["gamma"] if gamma is None else gamma
    Fc, inl = _start(start, c0, c1, T0, T1, p["x0"], p["x1"], g, p["mask"], K0=K, K1=K)
    return T1.mT @ Fc @ T0, inl, (c0, c1, g)


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_start_rejects_a_second_motion(seed: int) -> None:
    p = _pair_with_second_motion(seed)
    F, inl, _ = _run(PoseLibStart(threshold_px=2.0, min_weight=0.0), p)
    assert _inlier_error(p, weighted_eight_point(p["x0"], p["x1"], p["gamma"])) > 2.0
    assert _inlier_error(p, F) < 0.8
    true = p["inlier"][0]
    assert float((inl[0] & true).sum() / inl[0].sum()) > 0.95
    assert float((inl[0] & true).sum() / true.sum()) > 0.9


def test_gamma_sets_the_prosac_order_and_min_weight_the_candidates() -> None:
    p = _pair_with_second_motion(5)
    start = PoseLibStart(threshold_px=2.0, max_iterations=20, min_iterations=20,
                         min_weight=0.0, refine_iterations=0)
    # the first PROSAC samples come from the best-ranked matches: ranking the second motion
    # first makes PoseLib return that motion
    g = torch.full_like(p["gamma"], 0.5)
    g[0, 200:280] = 0.99
    F, inl, _ = _run(start, p, g)
    assert int(inl[0, 200:280].sum()) > 60 and int(inl[0, :200].sum()) < 20
    g2 = p["gamma"].clone()
    g2[0, 200:] = 0.0  # only the true inliers are candidates
    F2, inl2, _ = _run(PoseLibStart(threshold_px=2.0, min_weight=0.05), p, g2)
    assert not bool(inl2[0, 200:].any()) and _inlier_error(p, F2) < 0.8


def test_matches_poselib_on_the_same_ordered_matches() -> None:
    p = _pair_with_second_motion(6)
    start = PoseLibStart(threshold_px=2.0, min_weight=0.0, max_iterations=1000)
    F, inl, _ = _run(start, p)
    order = np.argsort(-p["gamma"][0].numpy(), kind="stable")
    R, t, ref_inl, _ = relative_pose(p["x0"][0].numpy()[order], p["x1"][0].numpy()[order],
                                     K[0].numpy(), K[0].numpy(), start.ransac_options(),
                                     start.refine_iterations)
    assert np.array_equal(inl[0].numpy()[order], ref_inl)
    t = t / np.linalg.norm(t)
    E = np.array([[0, -t[2], t[1]], [t[2], 0, -t[0]], [-t[1], t[0], 0]]) @ R
    F_ref = np.linalg.inv(K[0].numpy()).T @ E @ np.linalg.inv(K[0].numpy())
    F_ref /= np.linalg.norm(F_ref)
    Fn = (F[0] / F[0].norm()).numpy()
    assert min(np.abs(Fn - F_ref).max(), np.abs(Fn + F_ref).max()) < 1e-9


def test_a_strict_min_weight_keeps_the_best_32_candidates() -> None:
    p = _pair_with_second_motion(7)
    g = p["gamma"].clone()
    g[0, :200] = 0.6  # nothing passes min_weight=0.95; the 32 best are 40..71
    g[0, 40:72] = 0.9
    _, inl, _ = _run(PoseLibStart(min_weight=0.95, refine_iterations=0), p, g)
    assert bool(inl.any()) and not bool(inl[0, :40].any()) and not bool(inl[0, 72:].any())


def test_too_few_valid_matches_fall_back_to_the_weighted_eight_point() -> None:
    p = _pair_with_second_motion(7)
    p["mask"] = p["mask"].clone()
    p["mask"][0, 4:] = False
    g = p["gamma"] * p["mask"]
    c0, c1, T0, T1 = _frame(p)
    Fc, inl = _start(PoseLibStart(), c0, c1, T0, T1, p["x0"], p["x1"], g, p["mask"], K0=K,
                     K1=K)
    ref = weighted_eight_point(c0, c1, g)
    assert torch.allclose(Fc, ref / ref.flatten(1).norm(dim=1)[:, None, None])
    assert not bool(inl.any())


def test_needs_intrinsics_and_valid_arguments() -> None:
    p = _pair_with_second_motion(8)
    c0, c1, T0, T1 = _frame(p)
    with pytest.raises(ValueError, match="K0 and K1"):
        _start(PoseLibStart(), c0, c1, T0, T1, p["x0"], p["x1"], p["gamma"], p["mask"])
    for kwargs in (dict(threshold_px=0.0), dict(max_iterations=0), dict(min_weight=1.0),
                   dict(min_iterations=5, max_iterations=2), dict(min_candidates=4)):
        with pytest.raises(ValueError):
            PoseLibStart(**kwargs)


def test_a_head_trains_and_validates_with_its_start() -> None:
    """model/start=poselib: the head's F_0 is PoseLib's; gamma_0 does not depend on it."""
    ds = SyntheticTwoView("synthetic_hard", num_pairs=2)
    b = collate_pairs([ds[0], ds[1]])

    def head(start):
        torch.manual_seed(0)
        return GeometryHead(g_init=WeightNet(INIT_CHANNELS, widths=(16, 16)),
                            g_ref=WeightNet(REF_CHANNELS, widths=(16, 16)),
                            solver=IHLSSolver(), iterations=1, start=start).eval()

    args = (b["x0"].double(), b["x1"].double(), b["tau"].float(), b["mask"],
            b["K0"].double(), b["K1"].double())
    with torch.no_grad():
        own = head(None)(*args)
        started = head(PoseLibStart())(*args)
    assert not torch.allclose(own["F"][0], started["F"][0])
    assert torch.allclose(own["weights"][0], started["weights"][0])
