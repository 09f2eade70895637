"""DFE and ∇-RANSAC heads, their expected loss, estimators and configs (issue #6)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import torch
from hydra import compose, initialize_config_dir
from hydra.utils import instantiate

from twoview.data import SyntheticTwoView, collate_pairs
from twoview.estimators import EstimatorResult, build
from twoview.losses import TwoViewLoss
from twoview.models import WeightNet
from twoview.models.baselines import (
    DFEHead,
    ExpectedTwoViewLoss,
    GradRansacHead,
    gumbel_topk_khot,
    masked_softmax,
)

CONF = Path(__file__).resolve().parents[2] / "conf"
KEYS = ("x0", "x1", "tau", "mask", "K0", "K1")


pytestmark = pytest.mark.usefixtures("one_thread")


def _batch(num: int, lo: int = 128, hi: int = 128, seed: int = 0) -> dict:
    ds = SyntheticTwoView("train", seed=seed, num_pairs=num, num_matches=(lo, hi),
                          max_matches=hi)
    return collate_pairs([ds[i] for i in range(num)])


@pytest.fixture(scope="module")
def padded() -> dict:
    return _batch(3, lo=64, hi=128)


def _dfe(width: int = 32, iterations: int = 5) -> DFEHead:
    torch.manual_seed(0)
    return DFEHead(WeightNet(8, (width,) * 3), WeightNet(10, (width,) * 3), iterations)


def _grad(width: int = 32, hyps: int = 16) -> GradRansacHead:
    torch.manual_seed(0)
    return GradRansacHead(WeightNet(8, (width,) * 3), num_hypotheses=hyps)


def _run(head, b: dict) -> dict:
    return head(*(b[k] for k in KEYS))


def test_masked_softmax_padding_and_sum(padded):
    m = padded["mask"]
    assert (~m).any(), "the fixture must contain padding"
    w = masked_softmax(torch.randn(m.shape, dtype=torch.float64) * 5, m)
    assert torch.all(w[~m] == 0)
    torch.testing.assert_close(w.sum(-1), torch.ones(m.shape[0], dtype=torch.float64))


def test_dfe_contract_and_softmax_weights(padded):
    head = _dfe(iterations=5)
    out = _run(head, padded)
    b, n = padded["mask"].shape
    m = padded["mask"]
    assert len(out["F"]) == 6 and len(out["weights"]) == 6
    for F, w in zip(out["F"], out["weights"]):
        assert F.shape == (b, 3, 3) and torch.isfinite(F).all()
        torch.testing.assert_close(F.flatten(1).norm(dim=1), torch.ones(b, dtype=F.dtype))
        assert w.shape == (b, n) and torch.all(w[~m] == 0) and torch.all(w[m] > 0)
        torch.testing.assert_close(w.double().sum(-1), torch.ones(b, dtype=torch.float64))
    assert out["iterations"].shape == (b, 5) and out["iterations"].dtype == torch.int64
    assert out["kkt_residual"].shape == (b, 5) and not out["degenerate"].any()
    assert out["converged"].shape == (b,) and out["converged"].all()


def test_gradransac_contract(padded):
    head = _grad(hyps=16)
    out = _run(head, padded)
    b, n = padded["mask"].shape
    assert len(out["F"]) == 16 and out["hypotheses"].shape == (b, 16, 3, 3)
    assert out["hypothesis_probs"].shape == (b, 16)
    torch.testing.assert_close(out["hypothesis_probs"].sum(-1), torch.ones(b, dtype=torch.float64))
    assert torch.all(out["scores"].diff(dim=-1) >= 0), "hypotheses sorted, best last"
    torch.testing.assert_close(out["F"][-1], out["hypotheses"][:, -1])
    (w,) = out["weights"]
    assert w.shape == (b, n) and torch.all(w[~padded["mask"]] == 0)
    assert out["iterations"].shape == (b, 15) and out["converged"].all()


def test_gumbel_topk_khot(padded):
    m = padded["mask"]
    logp = torch.randn(m.shape, dtype=torch.float64, requires_grad=True)
    s = gumbel_topk_khot(logp, m, 8, 1.0, 5)
    assert s.shape == (m.shape[0], 5, m.shape[1])
    assert torch.all(s[~m[:, None].expand_as(s)] == 0)
    assert set(s.detach().unique().tolist()) <= {0.0, 1.0}
    torch.testing.assert_close(s.detach().sum(-1), torch.full(s.shape[:2], 8.0, dtype=s.dtype))
    (s * torch.randn_like(s)).sum().backward()
    assert torch.isfinite(logp.grad).all() and logp.grad.abs().sum() > 0


@pytest.mark.parametrize("kind", ["dfe", "gradransac"])
def test_gradients_reach_the_networks(padded, kind):
    head = _dfe() if kind == "dfe" else _grad()
    loss = TwoViewLoss(lambda_cls=0.0) if kind == "dfe" else ExpectedTwoViewLoss()
    out = _run(head, padded)
    total, _ = loss(out["F"], padded, valid=out["converged"], weights=out["weights"])
    total.backward()
    nets = [head.g_init, head.g_ref] if kind == "dfe" else [head.scorer]
    for net in nets:
        grads = [p.grad for p in net.parameters() if p.grad is not None]
        assert grads and all(torch.isfinite(g).all() for g in grads)
        assert sum(float(g.abs().sum()) for g in grads) > 0


def test_expected_loss_uniform_equals_plain_mean(padded):
    """With a huge temperature q is uniform and the expectation is TwoViewLoss's mean."""
    out = _run(_grad(hyps=4), padded)
    plain, _ = TwoViewLoss(lambda_cls=0.0)(out["F"], padded)  # ExpectedTwoViewLoss's default
    expected, _ = ExpectedTwoViewLoss(score_temperature=1e9)(out["F"], padded)
    torch.testing.assert_close(expected, plain)


def _overfit(head, loss, b: dict, steps: int = 60) -> tuple[float, float]:
    """Mean loss of the first and last 5 of ``steps`` Adam(1e-3) steps on one batch."""
    opt = torch.optim.Adam(head.parameters(), lr=1e-3)
    losses = []
    for _ in range(steps):
        out = _run(head, b)
        total, _ = loss(out["F"], b, valid=out["converged"], weights=out["weights"])
        opt.zero_grad()
        total.backward()
        opt.step()
        losses.append(float(total.detach()))
    return float(np.mean(losses[:5])), float(np.mean(losses[-5:]))


def test_dfe_overfits_one_batch():
    """4 pairs, N=128, 60 steps: the mean loss of the last 5 steps is well below the first 5."""
    torch.manual_seed(0)
    first, last = _overfit(_dfe(), TwoViewLoss(lambda_cls=1.0), _batch(4))
    assert last < first / 1.8, (first, last)


def test_gradransac_overfits_one_batch():
    """4 pairs, N=128, H=32, 60 steps (BCE on), seed 0: the loss falls.

    The expected loss is stochastic (Gumbel sampling), hence the smaller margin.
    """
    torch.manual_seed(0)
    first, last = _overfit(_grad(hyps=32), ExpectedTwoViewLoss(lambda_cls=1.0), _batch(4))
    assert last < first / 1.25, (first, last)


@pytest.fixture(scope="module")
def tiny() -> dict:
    return _batch(3, lo=200, hi=200, seed=1)


@pytest.mark.parametrize("name", ["dfe", "gradransac"])
def test_estimators_on_tiny_split(tiny, name):
    head = _dfe() if name == "dfe" else _grad()
    est = build(name, head=head)
    results = est.estimate_batch(tiny)
    assert len(results) == 3
    for i, r in enumerate(results):
        assert isinstance(r, EstimatorResult) and r.success, r.info
        assert r.R.shape == (3, 3) and r.t.shape == (3,) and r.F.shape == (3, 3)
        np.testing.assert_allclose(r.R @ r.R.T, np.eye(3), atol=1e-6)
        single = est(tiny["x0"][i], tiny["x1"][i], tiny["K0"][i], tiny["K1"][i], tiny["tau"][i])
        assert single.success and single.inliers.shape == (200,)


@pytest.mark.parametrize("name", ["dfe", "gradransac"])
def test_estimator_checkpoint_paths(tmp_path, tiny, name):
    import lightning as L

    from twoview.lit import GeometryHeadModule

    with pytest.raises(ValueError, match="ckpt"):
        build(name)
    with pytest.raises(FileNotFoundError, match="missing.ckpt"):
        build(name, ckpt=tmp_path / "missing.ckpt")
    cfg = _compose(f"synthetic_{name}", ["model.g_init.widths=[8]", "model.g_ref.widths=[8]"]
                   if name == "dfe" else ["model.scorer.widths=[8]"])
    module = GeometryHeadModule(model=cfg.module.model, loss=cfg.module.loss)
    trainer = L.Trainer(accelerator="cpu", logger=False, enable_checkpointing=False,
                        enable_progress_bar=False, enable_model_summary=False)
    trainer.strategy.connect(module)
    path = tmp_path / f"{name}.ckpt"
    trainer.save_checkpoint(path)
    est = build(name, ckpt=path)
    r = est.estimate_batch(tiny)[0]
    assert r.success


def _compose(experiment: str, overrides: list[str] | None = None):
    with initialize_config_dir(config_dir=str(CONF), version_base="1.3"):
        return compose(config_name="train",
                       overrides=[f"experiment={experiment}", *(overrides or [])])


@pytest.mark.parametrize("name", ["dfe", "gradransac"])
def test_experiment_configs_compose(name):
    cfg = _compose(f"synthetic_{name}")
    module = instantiate(cfg.module)
    head_cls = DFEHead if name == "dfe" else GradRansacHead
    assert isinstance(module.head, head_cls)
    if name == "gradransac":
        assert isinstance(module.loss, ExpectedTwoViewLoss)
        assert module.loss.inlier_threshold_px == module.head.inlier_threshold_px
    else:
        assert module.head.iterations == 5
    for est in ("dfe", "gradransac"):
        with initialize_config_dir(config_dir=str(CONF), version_base="1.3"):
            ecfg = compose(config_name="eval", overrides=[f"estimator={est}", "ckpt=x.ckpt"])
        assert ecfg.estimator.name == est


def test_trained_baselines_report_their_settings() -> None:
    """Results tables call settings() on every estimator: the DFE and grad-RANSAC heads have
    no start or schedule of their own: neither is reported, and they still report."""
    b = _batch(1, lo=64, hi=96)
    for name, head in (("dfe", _dfe(8, 2)), ("gradransac", _grad(8, 16))):
        est = build(name, head=head)
        settings = est.settings()
        assert not {"start", "schedule"} & set(settings)
        assert len(est.estimate_batch(b)) == 1
