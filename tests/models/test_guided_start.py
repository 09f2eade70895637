"""GuidedStart: the hypothesize-and-verify start F_0 of the geometry head."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from twoview.data import SyntheticTwoView, collate_pairs
from twoview.geometry import normalize_points, sampson_distance, weighted_eight_point
from twoview.models import (
    INIT_CHANNELS,
    REF_CHANNELS,
    GeometryHead,
    GuidedStart,
    IHLSSolver,
    WeightNet,
)

f64 = torch.float64


pytestmark = pytest.mark.usefixtures("one_thread")


def _start(start, c0, c1, T0, T1, x0, x1, gamma, mask, K0=None, K1=None):
    """Call a start through the head's frame contract; (Fc, inliers)."""
    from twoview.models import HeadFrame

    feats = torch.zeros(*c0.shape[:2], 8, dtype=torch.float64)
    fit = start(HeadFrame(x0, x1, c0, c1, T0, T1, mask != 0, feats, K0, K1), gamma)
    return fit.Fc, fit.inliers


def _rotation(axis: np.ndarray, deg: float) -> np.ndarray:
    axis = axis / np.linalg.norm(axis)
    k = np.array([[0, -axis[2], axis[1]], [axis[2], 0, -axis[0]], [-axis[1], axis[0], 0]])
    a = np.deg2rad(deg)
    return np.eye(3) + np.sin(a) * k + (1 - np.cos(a)) * k @ k


def _pair_with_second_motion(seed: int) -> dict:
    """200 inliers, an 80-match cluster of a second rigid motion, 120 uniform outliers.

    The cluster is geometrically consistent (its own F), so it pulls any all-match
    least-squares fit; it is smaller than the inlier set, so consensus rejects it.
    """
    rng = np.random.default_rng(seed)
    K = np.array([[600.0, 0, 320], [0, 600.0, 240], [0, 0, 1]])

    def view(X0: np.ndarray, R: np.ndarray, t: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        X1 = X0 @ R.T + t
        x0 = X0[:, :2] / X0[:, 2:] * 600 + [320, 240]
        x1 = X1[:, :2] / X1[:, 2:] * 600 + [320, 240]
        return x0 + rng.normal(0, 0.5, x0.shape), x1 + rng.normal(0, 0.5, x1.shape)

    R, t = _rotation(rng.normal(size=3), 12.0), np.array([1.0, 0.1, 0.05])
    X = np.c_[rng.uniform(-2, 2, (200, 2)), rng.uniform(4, 9, 200)]
    a0, a1 = view(X, R, t)
    R2, t2 = _rotation(rng.normal(size=3), 20.0), np.array([-0.6, 0.5, 0.3])
    Xo = np.c_[rng.uniform(-0.7, 0.7, (80, 2)), rng.uniform(4, 6, 80)]
    b0, b1 = view(Xo, R2, t2)
    u0, u1 = rng.uniform([0, 0], [640, 480], (2, 120, 2))
    x0 = np.concatenate([a0, b0, u0])
    x1 = np.concatenate([a1, b1, u1])
    F = np.linalg.inv(K).T @ np.array([[0, -t[2], t[1]], [t[2], 0, -t[0]], [-t[1], t[0], 0]]) @ R
    F = F @ np.linalg.inv(K)
    inlier = np.r_[np.ones(200, bool), np.zeros(200, bool)]
    # informative but imperfect weights: both consistent groups look like inliers
    gamma = np.r_[np.full(280, 0.9), np.full(120, 0.1)]
    t_ = lambda a, dt=f64: torch.as_tensor(a, dtype=dt)[None]  # noqa: E731
    return {"x0": t_(x0), "x1": t_(x1), "F": t_(F), "inlier": t_(inlier, torch.bool),
            "gamma": t_(gamma), "mask": torch.ones(1, 400, dtype=torch.bool)}


def _frame(p: dict) -> tuple[torch.Tensor, ...]:
    w = p["mask"].to(f64)
    c0, T0 = normalize_points(p["x0"], w)
    c1, T1 = normalize_points(p["x1"], w)
    return c0, c1, T0, T1


def _inlier_error(p: dict, F: torch.Tensor) -> float:
    return float(sampson_distance(p["x0"], p["x1"], F)[p["inlier"]].median())


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_consensus_rejects_a_second_motion(seed: int) -> None:
    p = _pair_with_second_motion(seed)
    c0, c1, T0, T1 = _frame(p)
    init = GuidedStart(eval_num_hypotheses=512, threshold_px=2.0).eval()
    Fc, inliers = _start(init, c0, c1, T0, T1, p["x0"], p["x1"], p["gamma"], p["mask"])
    F = T1.mT @ Fc @ T0
    plain = weighted_eight_point(p["x0"], p["x1"], p["gamma"])
    assert _inlier_error(p, plain) > 2.0  # the all-match fit is dragged off
    assert _inlier_error(p, F) < 0.8  # noise level (sigma 0.5 px per coordinate)
    true = p["inlier"][0]
    precision = float((inliers[0] & true).sum() / inliers[0].sum())
    recall = float((inliers[0] & true).sum() / true.sum())
    assert precision > 0.95 and recall > 0.9


def test_eval_is_repeatable_and_gamma_gets_a_gradient() -> None:
    p = _pair_with_second_motion(3)
    c0, c1, T0, T1 = _frame(p)
    init = GuidedStart(eval_num_hypotheses=256).eval()
    gamma = p["gamma"].clone().requires_grad_(True)
    Fa, ia = _start(init, c0, c1, T0, T1, p["x0"], p["x1"], gamma, p["mask"])
    Fb, ib = _start(init, c0, c1, T0, T1, p["x0"], p["x1"], gamma, p["mask"])
    assert torch.equal(Fa, Fb) and torch.equal(ia, ib)
    (Fa * torch.randn(3, 3, dtype=f64)).sum().backward()
    g = gamma.grad
    assert g is not None and bool(torch.isfinite(g).all())
    assert float(g[ia].abs().sum()) > 0 and float(g[~ia].abs().sum()) == 0  # LO set only


def test_tiny_consensus_falls_back_to_the_weighted_eight_point() -> None:
    p = _pair_with_second_motion(4)
    c0, c1, T0, T1 = _frame(p)
    init = GuidedStart(eval_num_hypotheses=8, threshold_px=1e-9).eval()
    Fc, _ = _start(init, c0, c1, T0, T1, p["x0"], p["x1"], p["gamma"], p["mask"])
    assert torch.allclose(Fc, weighted_eight_point(c0, c1, p["gamma"]))


@pytest.mark.parametrize("kwargs", [dict(num_hypotheses=0), dict(threshold_px=0.0),
                                    dict(score_points=4), dict(refine_steps=-1)])
def test_bad_arguments(kwargs: dict) -> None:
    with pytest.raises(ValueError):
        GuidedStart(**kwargs)


def test_head_with_guided_init_trains_both_nets() -> None:
    ds = SyntheticTwoView("train", num_pairs=2, num_matches=(96, 128), max_matches=128)
    b = collate_pairs([ds[i] for i in range(2)])
    torch.manual_seed(0)
    head = GeometryHead(WeightNet(INIT_CHANNELS, (16, 16)), WeightNet(REF_CHANNELS, (16, 16)),
                        IHLSSolver(max_iters=200), iterations=1,
                        start=GuidedStart(num_hypotheses=32, score_points=64))
    out = head(b["x0"], b["x1"], b["tau"], b["mask"], b["K0"], b["K1"])
    assert len(out["F"]) == 2 and all(bool(torch.isfinite(F).all()) for F in out["F"])
    loss = sum((F * torch.randn(3, 3)).sum() for F in out["F"])
    loss.backward()
    for net in (head.g_init, head.g_ref):
        grads = [q.grad for q in net.parameters() if q.grad is not None]
        assert grads and all(bool(torch.isfinite(g).all()) for g in grads)
        assert sum(float(g.abs().sum()) for g in grads) > 0


def _padded(pairs: list[dict], n: int) -> dict:
    """Stack single-pair dicts, zero-padded (mask False) to n matches."""
    out = {}
    for key in ("x0", "x1", "gamma", "mask"):
        rows = []
        for p in pairs:
            v = p[key][0]
            pad = torch.zeros((n - v.shape[0], *v.shape[1:]), dtype=v.dtype)
            rows.append(torch.cat([v, pad]))
        out[key] = torch.stack(rows)
    return out


def test_eval_samples_do_not_depend_on_the_batch_or_its_padding() -> None:
    """A pair gets the same hypotheses, scoring subset and F_0 alone or in a padded batch."""
    pairs = [_pair_with_second_motion(s) for s in (5, 6, 7)]
    for p, k in zip(pairs, (400, 300, 350), strict=True):  # different match counts
        for key in ("x0", "x1", "gamma", "mask"):
            p[key] = p[key][:, :k]
    init = GuidedStart(eval_num_hypotheses=200, score_points=320).eval()
    batch = _padded(pairs, 420)
    c0, c1, T0, T1 = _frame(batch)
    zero = torch.zeros((), dtype=f64)
    c0 = torch.where(batch["mask"][..., None], c0, zero)
    c1 = torch.where(batch["mask"][..., None], c1, zero)
    Fb, ib = _start(init, c0, c1, T0, T1, batch["x0"], batch["x1"], batch["gamma"], batch["mask"])
    for i, p in enumerate(pairs):
        Fs, is_ = _start(init, *_frame(p), p["x0"], p["x1"], p["gamma"], p["mask"])
        k = p["mask"].shape[1]
        assert torch.equal(is_[0], ib[i, :k]) and not bool(ib[i, k:].any())
        torch.testing.assert_close(Fs[0], Fb[i], rtol=0, atol=1e-10)


def test_training_draws_from_the_global_generator() -> None:
    p = _pair_with_second_motion(8)
    init = GuidedStart(num_hypotheses=16, score_points=64).train()
    torch.manual_seed(1)
    Fa, _ = _start(init, *_frame(p), p["x0"], p["x1"], p["gamma"], p["mask"])
    torch.manual_seed(1)
    Fb, _ = _start(init, *_frame(p), p["x0"], p["x1"], p["gamma"], p["mask"])
    torch.manual_seed(2)
    Fc, _ = _start(init, *_frame(p), p["x0"], p["x1"], p["gamma"], p["mask"])
    assert torch.equal(Fa, Fb) and not torch.equal(Fa, Fc)
