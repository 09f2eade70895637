"""MatcherModule and EndToEndModule on rendered pairs: fit, gradients, checkpoints."""

from __future__ import annotations

from pathlib import Path

import lightning as L
import pytest
import torch

from twoview.data import RenderedTwoView, collate_pairs
from twoview.data.supervised import WithGTMatches, virtual_matches
from twoview.estimators.checkpoints import head_from_checkpoint
from twoview.geometry import fundamental_from_essential, sampson_distance, skew
from twoview.lit import EndToEndModule, ImagePairDataModule, MatcherModule
from twoview.models.matchers import Matches, pad_matches

SIZE = (96, 128)
MATCHER = {"_target_": "twoview.models.matchers.LoFTRMatcher", "config": "outdoor",
           "coarse_threshold": 0.02, "border_removal": 1}
MATCH_LOSS = {"_target_": "twoview.models.matchers.LoFTRLoss"}
HEAD = {
    "_target_": "twoview.models.GeometryHead", "iterations": 1,
    "g_init": {"_target_": "twoview.models.WeightNet", "in_channels": 8, "widths": [16, 16]},
    "g_ref": {"_target_": "twoview.models.WeightNet", "in_channels": 10, "widths": [16, 16]},
    "solver": {"_target_": "twoview.models.IHLSSolver", "max_iters": 20, "tol": 1e-6},
    "tau_schema": ["loftr.coarse_conf", "loftr.coarse_desc_l2", "loftr.coarse_desc_cos",
                   "loftr.fine_std"],  # the head reads LoFTR's tau
}
TWG = {"_target_": "twoview.losses.TwoViewLoss", "lambda_cls": 0.0}


def _rendered(split: str, n: int) -> dict:
    return {"_target_": "twoview.data.RenderedTwoView", "split": split, "num_pairs": n,
            "image_size": list(SIZE)}


@pytest.fixture(scope="module")
def batch() -> dict:
    ds = WithGTMatches(RenderedTwoView("train", num_pairs=2, image_size=SIZE), num=64)
    return collate_pairs([ds[0], ds[1]])


def _trainer(tmp_path: Path, **kwargs) -> L.Trainer:
    return L.Trainer(accelerator="cpu", devices=1, logger=False, enable_progress_bar=False,
                     enable_model_summary=False, default_root_dir=tmp_path, **kwargs)


def test_gt_matches_satisfy_the_gt_epipolar_geometry(batch: dict) -> None:
    T = batch["T_0to1"].double()
    F = fundamental_from_essential(skew(T[:, :3, 3]) @ T[:, :3, :3], batch["K0"].double(),
                                   batch["K1"].double())
    d = sampson_distance(batch["x0_gt"].double(), batch["x1_gt"].double(), F)
    assert batch["x0_gt"].shape == (2, 64, 2)
    assert batch["gt_source"] == ["depth", "depth"]
    assert float(d.max()) < 0.05


def test_virtual_matches_are_exact() -> None:
    import numpy as np

    K = torch.tensor([[300.0, 0, 160], [0, 300.0, 120], [0, 0, 1]])
    T = torch.eye(4)
    T[:3, 3] = torch.tensor([0.3, 0.0, 0.05])
    x0, x1 = virtual_matches(K, K, T, (240, 320), 100, np.random.default_rng(0))
    F = fundamental_from_essential(skew(T[None, :3, 3]) @ T[None, :3, :3], K[None], K[None])
    d = sampson_distance(x0[None].double(), x1[None].double(), F.double())
    assert x0.shape == (100, 2) and float(d.max()) < 1e-3


def test_pad_matches_keeps_the_graph_and_the_most_confident() -> None:
    k0 = torch.arange(10, dtype=torch.float32).repeat(2, 1).T.contiguous()
    k1 = k0.clone().requires_grad_(True)
    tau = torch.zeros(10, 4)
    tau[:, 0] = torch.tensor([0.1, 0.9, 0.5, 0.2, 0.8, 0.3, 0.7, 0.6, 0.4, 0.05])
    b = torch.tensor([0, 0, 0, 0, 0, 0, 1, 1, 1, 1])
    out = pad_matches(Matches(k0, k1, b, tau, batch_size=3), max_matches=4, min_length=8)
    assert out["x0"].shape == (3, 8, 2)  # N >= 8 for the 8-point solve
    assert out["mask"].sum(-1).tolist() == [4, 4, 0]
    assert out["num_matches"].tolist() == [6, 4, 0]
    kept0 = sorted(out["x0"][0, out["mask"][0], 0].tolist())
    assert kept0 == [1.0, 2.0, 4.0, 5.0]  # the 4 most confident of pair 0
    out["x1"].sum().backward()
    assert k1.grad[[1, 2, 4, 5]].eq(1).all() and k1.grad[[0, 3]].eq(0).all()


@pytest.mark.slow  # a subprocess or training run of more than 10 s
def test_matcher_module_overfits_one_batch(batch: dict) -> None:
    torch.manual_seed(0)
    module = MatcherModule(MATCHER, MATCH_LOSS, lr=1e-3, weight_decay=0.0)
    opt = module.configure_optimizers()["optimizer"]
    module.train()
    losses = []
    for _ in range(8):
        opt.zero_grad()
        loss = module.loss(module.matcher.forward_train(batch, _spv(batch)), _spv(batch))[0]
        loss.backward()
        opt.step()
        losses.append(float(loss.detach()))
    assert all(torch.isfinite(torch.tensor(losses)))
    assert losses[-1] < 0.7 * losses[0], losses


def _spv(batch: dict) -> dict:
    from twoview.models.matchers.loftr_supervision import coarse_supervision

    return coarse_supervision(batch)


@pytest.mark.parametrize("stage", ["matcher", "head", "end2end"])
def test_stage_fast_dev_run_on_rendered(tmp_path: Path, stage: str) -> None:
    dm = ImagePairDataModule(_rendered("train", 4), _rendered("val", 2), batch_size=2,
                             num_gt_matches=64)
    if stage == "matcher":
        module = MatcherModule(MATCHER, MATCH_LOSS, lr=1e-4)
    else:
        module = EndToEndModule(MATCHER, HEAD, TWG, MATCH_LOSS, freeze_matcher=stage == "head",
                                lr=1e-4, max_matches=256)
    trainer = _trainer(tmp_path, fast_dev_run=True)
    trainer.fit(module, datamodule=dm)
    metrics = trainer.callback_metrics
    assert torch.isfinite(metrics["train/loss"])
    if stage == "matcher":
        assert "val/precision" in metrics and "train/loss_c" in metrics
    else:
        assert "val/auc@5" in metrics and "val/num_matches" in metrics


def test_end2end_gradients_reach_matcher_and_head(batch: dict) -> None:
    torch.manual_seed(0)
    module = EndToEndModule(MATCHER, HEAD, TWG, MATCH_LOSS, lr=1e-4, max_matches=256)
    module.train()
    matches, loss_match, _ = module.train_matches(batch)
    out = module.head(matches["x0"], matches["x1"], matches["tau"], matches["mask"],
                      batch["K0"], batch["K1"])
    twg, _ = module.loss(out["F"], {**batch, **matches}, valid=out["converged"])
    (twg + loss_match.to(twg.dtype)).backward()
    grads = {name: p.grad for name, p in module.named_parameters() if p.grad is not None}
    assert any(n.startswith("matcher.loftr.backbone") for n in grads)
    assert any(n.startswith("head.g_ref") for n in grads)
    assert all(torch.isfinite(g).all() for g in grads.values())
    fine = [g for n, g in grads.items() if n.startswith("matcher.loftr.loftr_fine")]
    assert fine and any(float(g.abs().sum()) > 0 for g in fine)


def test_frozen_matcher_gets_no_gradient(tmp_path: Path) -> None:
    module = EndToEndModule(MATCHER, HEAD, TWG, MATCH_LOSS, freeze_matcher=True)
    module.train()
    assert not module.matcher.training
    trainable = {n for n, p in module.named_parameters() if p.requires_grad}
    assert trainable and all(n.startswith("head.") for n in trainable)


def test_end2end_checkpoint_round_trip(tmp_path: Path) -> None:
    torch.manual_seed(0)
    module = EndToEndModule(MATCHER, HEAD, TWG, MATCH_LOSS, max_matches=128)
    trainer = _trainer(tmp_path, max_steps=0)
    trainer.strategy.connect(module)
    path = tmp_path / "e2e.ckpt"
    trainer.save_checkpoint(path)
    loaded = EndToEndModule.load_from_checkpoint(str(path))
    for key, value in module.state_dict().items():
        assert torch.equal(value, loaded.state_dict()[key]), key
    head, hparams = head_from_checkpoint(path)
    assert type(head) is type(module.head) and hparams["max_matches"] == 128
    for key, value in module.head.state_dict().items():
        assert torch.equal(value, head.state_dict()[key]), key
    # the learned estimator and the matcher weights both come from the same file
    from twoview.estimators import build
    from twoview.models.matchers import LoFTRMatcher

    est = build("learned", ckpt=str(path))
    assert est.head.iterations == 1
    matcher = LoFTRMatcher("outdoor", weights=str(path))
    for key, value in module.matcher.loftr.state_dict().items():
        assert torch.equal(value, matcher.loftr.state_dict()[key]), key
    # stage 3 starts from a stage-2 head
    init = EndToEndModule(MATCHER, HEAD, TWG, MATCH_LOSS, head_weights=str(path))
    for key, value in module.head.state_dict().items():
        assert torch.equal(value, init.head.state_dict()[key]), key


def test_trainable_matcher_starts_in_training_mode() -> None:
    # Lightning keeps each sub-module's mode at fit start: BatchNorm must be in train mode
    assert MatcherModule(MATCHER, MATCH_LOSS).matcher.loftr.backbone.training
    e2e = EndToEndModule(MATCHER, HEAD, TWG, MATCH_LOSS)
    assert e2e.matcher.loftr.backbone.training
    frozen = EndToEndModule(MATCHER, HEAD, TWG, MATCH_LOSS, freeze_matcher=True)
    assert not frozen.matcher.loftr.backbone.training
