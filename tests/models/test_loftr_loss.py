"""LoFTRLoss (hand-computed focal / fine terms, degenerate cases) and LoFTRMatcher.forward_train.

The end-to-end checks use random LoFTR weights (nothing is downloaded) on two rendered
120 x 160 pairs; coarse threshold 0 so that the untrained dual softmax predicts matches.
"""

from __future__ import annotations

import math

import pytest
import torch
from torch.utils.data import default_collate

from twoview.data import RenderedTwoView
from twoview.models.matchers import LoFTRLoss, LoFTRMatcher, coarse_supervision

H, W = 120, 160
L = (H // 8) * (W // 8)


def _fake_out(spv: dict, seed: int = 0) -> dict:
    """A prediction dict: GT matches as pads plus random predictions, leaf tensors."""
    g = torch.Generator().manual_seed(seed)
    b = torch.cat([torch.randint(0, 2, (30,), generator=g), spv["spv_b_ids"]])
    i = torch.cat([torch.randint(0, L, (30,), generator=g), spv["spv_i_ids"]])
    j = torch.cat([torch.randint(0, L, (30,), generator=g), spv["spv_j_ids"]])
    m = len(b)
    conf = torch.rand(2, L, L, generator=g) * 0.1
    expec_f = torch.cat([torch.rand(m, 2, generator=g) * 2 - 1,
                         torch.rand(m, 1, generator=g) + 0.1], 1)
    return {"conf_matrix": conf.requires_grad_(), "expec_f": expec_f.requires_grad_(),
            "b_ids": b, "i_ids": i, "j_ids": j,
            "gt_mask": torch.arange(m) >= 30}


def test_focal_loss_hand_computed() -> None:
    conf = torch.tensor([[[0.7, 0.1], [0.2, 0.6]]])
    gt = torch.tensor([[[True, False], [False, False]]])
    a = 0.25
    pos = -a * 0.3**2 * math.log(0.7)
    neg = [-a * c**2 * math.log(1 - c) for c in (0.1, 0.2, 0.6)]
    loss = LoFTRLoss().coarse_loss(conf, gt)
    assert float(loss) == pytest.approx(pos + sum(neg) / 3, rel=1e-5)
    weighted = LoFTRLoss(pos_weight=2.0, neg_weight=0.5).coarse_loss(conf, gt)
    assert float(weighted) == pytest.approx(2 * pos + 0.5 * sum(neg) / 3, rel=1e-5)
    valid = torch.tensor([[[True, True], [True, False]]])  # cell pair (1, 1) is padding
    assert float(LoFTRLoss().coarse_loss(conf, gt, valid)) == pytest.approx(
        pos + sum(neg[:2]) / 2, rel=1e-5)
    # gamma = 0, alpha = 1: plain balanced cross-entropy
    ce = LoFTRLoss(focal_alpha=1.0, focal_gamma=0.0).coarse_loss(conf, gt)
    assert float(ce) == pytest.approx(
        -math.log(0.7) - sum(math.log(1 - c) for c in (0.1, 0.2, 0.6)) / 3, rel=1e-5)


def test_fine_loss_hand_computed() -> None:
    expec_f = torch.tensor([[0.1, 0.2, 0.5], [0.0, 0.0, 1.0], [0.3, 0.3, 0.25]])
    gt = torch.tensor([[0.2, 0.2], [0.5, -0.5], [2.0, 0.0]])  # the last is outside the window
    w = [2 / (7 / 3), 1 / (7 / 3)]  # 1 / std over the mean of all three (2, 1, 4)
    expected = (w[0] * 0.01 + w[1] * 0.5) / 2
    assert float(LoFTRLoss().fine_loss(expec_f, gt)) == pytest.approx(expected, rel=1e-5)
    assert float(LoFTRLoss(fine_correct_thr=0.3).fine_loss(expec_f, gt)) == pytest.approx(
        w[0] * 0.01, rel=1e-5)
    # the weights are detached: no gradient reaches the std
    leaf = expec_f.clone().requires_grad_()
    LoFTRLoss().fine_loss(leaf, gt).backward()
    assert leaf.grad is not None and float(leaf.grad[:, 2].abs().max()) == 0.0
    # d/dx of mean_k w_k ||x_k - gt_k||^2 over the 2 correct entries; 0 on the incorrect one
    want = torch.zeros(3, 3)
    want[:2, :2] = torch.tensor(w)[:, None] * (expec_f[:2, :2] - gt[:2])
    torch.testing.assert_close(leaf.grad, want)


def test_loss_prefers_ground_truth(spv: dict) -> None:
    loss = LoFTRLoss()
    good = spv["conf_gt"].float() * 0.9 + 1e-4
    uniform = torch.full_like(good, 1.0 / L)
    assert float(loss.coarse_loss(good, spv["conf_gt"])) < 0.1 * float(
        loss.coarse_loss(uniform, spv["conf_gt"]))


def test_total_logs_and_gradients(spv: dict) -> None:
    out = _fake_out(spv)
    total, logs = LoFTRLoss(coarse_weight=2.0, fine_weight=0.5)(out, spv)
    assert set(logs) == {"loss_c", "loss_f", "num_gt", "coarse_precision"}
    assert float(total.detach()) == pytest.approx(
        2 * float(logs["loss_c"]) + 0.5 * float(logs["loss_f"]), rel=1e-5)
    assert float(logs["loss_f"]) > 0
    assert float(logs["num_gt"]) == float(spv["num_gt"].float().mean())
    assert not any(v.requires_grad for v in logs.values())
    total.backward()
    for key in ("conf_matrix", "expec_f"):
        grad = out[key].grad
        assert grad is not None and bool(torch.isfinite(grad).all()) and float(grad.abs().sum()) > 0


def test_coarse_precision(spv: dict) -> None:
    out = _fake_out(spv)
    k = 5
    gt_b, gt_i, gt_j = spv["spv_b_ids"][:k], spv["spv_i_ids"][:k], spv["spv_j_ids"][:k]
    wrong_j = (gt_j + 1) % L  # a GT row has exactly one True column
    out.update(b_ids=torch.cat([gt_b, gt_b[:1], gt_b]), i_ids=torch.cat([gt_i, gt_i[:1], gt_i]),
               j_ids=torch.cat([gt_j, wrong_j[:1], gt_j]),
               gt_mask=torch.tensor([False] * (k + 1) + [True] * k),
               expec_f=out["expec_f"][: 2 * k + 1])
    _, logs = LoFTRLoss()(out, spv)
    assert float(logs["coarse_precision"]) == pytest.approx(k / (k + 1))
    out["gt_mask"] = torch.ones(2 * k + 1, dtype=torch.bool)  # nothing predicted
    _, logs = LoFTRLoss()(out, spv)
    assert float(logs["coarse_precision"]) == 0.0


def test_no_gt_and_no_correct_fine_entry_are_finite(batch: dict) -> None:
    empty = coarse_supervision(dict(batch, depth0=torch.zeros_like(batch["depth0"])))
    assert int(empty["num_gt"].sum()) == 0
    out = _fake_out(empty)  # predictions plus the single dummy pad
    total, logs = LoFTRLoss()(out, empty)
    assert bool(torch.isfinite(total)) and float(logs["loss_f"]) == 0.0
    assert float(logs["num_gt"]) == 0.0 and float(logs["coarse_precision"]) == 0.0
    total.backward()
    grad = out["conf_matrix"].grad
    assert bool(torch.isfinite(grad).all()) and float(grad.abs().sum()) > 0  # negatives
    assert bool(torch.isfinite(out["expec_f"].grad).all())
    # no fine entry at all
    none = LoFTRLoss().fine_loss(torch.zeros(0, 3, requires_grad=True), torch.zeros(0, 2))
    assert float(none.detach()) == 0.0 and none.requires_grad


def test_loss_rejects_bad_shapes(spv: dict) -> None:
    out = _fake_out(spv)
    with pytest.raises(ValueError, match="conf_gt"):
        LoFTRLoss()(dict(out, conf_matrix=out["conf_matrix"][:, 1:]), spv)
    with pytest.raises(ValueError, match="expec_f"):
        LoFTRLoss()(dict(out, expec_f=out["expec_f"][:, :2]), spv)
    with pytest.raises(ValueError, match="fine_correct_thr"):
        LoFTRLoss(fine_correct_thr=0.0)


# ---------------------------------------------------------------- LoFTRMatcher.forward_train


@pytest.fixture(scope="module")
def trained(batch: dict, spv: dict) -> dict:
    """One training step (forward_train, loss, backward) in train mode."""
    torch.manual_seed(0)
    matcher = LoFTRMatcher("outdoor", coarse_threshold=0.0)
    matcher.train()
    bn_before = matcher.loftr.backbone.bn1.running_mean.clone()
    out = matcher.forward_train(batch, spv)
    total, logs = LoFTRLoss()(out, spv)
    total.backward()
    return {"matcher": matcher, "out": out, "total": total, "logs": logs,
            "bn_before": bn_before}


def test_forward_train_outputs(trained: dict, spv: dict) -> None:
    out = trained["out"]
    m = out["b_ids"].shape[0]
    assert out["conf_matrix"].shape == (2, L, L) and out["conf_matrix"].requires_grad
    for key in ("b_ids", "i_ids", "j_ids"):
        assert out[key].shape == (m,) and out[key].dtype == torch.int64
    assert out["gt_mask"].shape == (m,) and out["gt_mask"].dtype == torch.bool
    assert out["expec_f"].shape == (m, 3) and out["expec_f"].requires_grad
    assert out["kpts0"].shape == (m, 2) and out["kpts1"].shape == (m, 2)
    assert out["conf"].shape == (m,) and out["conf"].requires_grad
    assert out["tau"].shape == (m, 4) and out["tau"].dtype == torch.float32
    assert out["tau"].requires_grad and out["kpts1"].requires_grad
    assert out["hw0_c"] == (H // 8, W // 8) and out["hw1_c"] == (H // 8, W // 8)
    gt = out["gt_mask"]
    assert int(gt.sum()) >= 200 and int((~gt).sum()) > 0  # kornia's pads and predictions
    b, i, j = out["b_ids"], out["i_ids"], out["j_ids"]
    assert bool(spv["conf_gt"][b[gt], i[gt], j[gt]].all())  # the pads are our GT matches
    torch.testing.assert_close(out["conf"], out["conf_matrix"][b, i, j])
    assert bool((out["conf"][~gt] > 0).all())
    # keypoints: cell pixels, plus the fine offset (radius 2 fine cells of 2 px) in image 1
    cell1 = torch.stack([j % (W // 8), j // (W // 8)], 1).float() * 8
    torch.testing.assert_close(out["kpts0"], torch.stack([i % (W // 8), i // (W // 8)], 1) * 8.0)
    torch.testing.assert_close(out["kpts1"], cell1 + out["expec_f"][:, :2] * 4)
    tau = out["tau"]
    torch.testing.assert_close(tau[:, 0], out["conf"])
    torch.testing.assert_close(tau[:, 3], out["expec_f"][:, 2])
    assert bool((tau[:, 1] >= 0).all()) and bool((tau[:, 2] >= -1e-6).all())
    assert bool(torch.isfinite(trained["total"]))


def test_forward_train_gradients(trained: dict) -> None:
    lo = trained["matcher"].loftr
    for name, mod in (("backbone", lo.backbone), ("loftr_coarse", lo.loftr_coarse),
                      ("loftr_fine", lo.loftr_fine)):
        grads = [p.grad for p in mod.parameters() if p.grad is not None]
        assert grads, name
        assert all(bool(torch.isfinite(g).all()) for g in grads), name
        assert sum(float(g.abs().sum()) for g in grads) > 0, name


def test_forward_train_modes(trained: dict) -> None:
    matcher = trained["matcher"]
    lo = matcher.loftr
    assert matcher.training and lo.backbone.training and lo.loftr_coarse.training
    assert not lo.coarse_matching.training and not lo.fine_matching.training
    assert lo.coarse_matching.train_pad_num_gt_min == 200
    # BatchNorm ran in training mode: its running statistics moved
    assert not torch.equal(lo.backbone.bn1.running_mean, trained["bn_before"])
    matcher.eval()
    assert not lo.backbone.training and not lo.coarse_matching.training
    matcher.train()
    assert lo.backbone.training and not lo.coarse_matching.training


def test_inference_unchanged_and_tau_consistent(batch: dict, spv: dict) -> None:
    torch.manual_seed(1)
    matcher = LoFTRMatcher("outdoor", coarse_threshold=0.0).eval()
    im0, im1 = batch["image0"], batch["image1"]
    before = matcher(im0, im1)
    with torch.no_grad():  # as in a validation step; eval mode: BatchNorm statistics stay
        out = matcher.forward_train(batch, spv)
        total, _ = LoFTRLoss()(out, spv)
    assert bool(torch.isfinite(total)) and not out["tau"].requires_grad
    assert bool(out["gt_mask"].any())  # kornia's padding branch ran all the same
    after = matcher(im0, im1)
    assert torch.equal(before.kpts0, after.kpts0) and torch.equal(before.kpts1, after.kpts1)
    assert torch.equal(before.tau, after.tau) and torch.equal(before.batch_idx, after.batch_idx)
    # the predicted entries are inference matches with the same keypoints and side features
    pred = ~out["gt_mask"]
    assert int(pred.sum()) > 0
    for b, k0, k1, tau in zip(out["b_ids"][pred], out["kpts0"][pred], out["kpts1"][pred],
                              out["tau"][pred]):
        hit = torch.nonzero((before.batch_idx == b) & (before.kpts0 == k0).all(1)).flatten()
        assert hit.numel() == 1
        torch.testing.assert_close(before.kpts1[hit[0]], k1.detach(), rtol=0, atol=1e-3)
        torch.testing.assert_close(before.tau[hit[0]], tau.detach(), rtol=1e-3, atol=1e-3)
    # inference in train mode never enters kornia's supervised branch
    # (kornia's branch would need the spv ids and would pad with zero-confidence matches)
    matcher.train()
    res = matcher(im0, im1)
    assert len(res) > 0 and bool((res.tau[:, 0] > 0).all())
    assert not matcher.loftr.coarse_matching.training


def test_forward_train_small_images_without_gt() -> None:
    ds = RenderedTwoView("train", seed=0, num_pairs=1, image_size=(96, 128))
    item = ds[0]
    small = default_collate([dict(item, depth1=torch.zeros_like(item["depth1"]))])
    sup = coarse_supervision(small)
    assert int(sup["num_gt"].sum()) == 0
    torch.manual_seed(0)
    matcher = LoFTRMatcher("outdoor", coarse_threshold=0.0)
    matcher.train()
    out = matcher.forward_train(small, sup)
    # budget 0.4 * 192 = 76 candidates < 200: half the budget is padded, all with the dummy
    gt = out["gt_mask"]
    assert int(gt.sum()) >= 76 // 2 and bool((out["i_ids"][gt] == 0).all())
    assert matcher.loftr.coarse_matching.train_pad_num_gt_min == 200
    total, logs = LoFTRLoss()(out, sup)
    assert bool(torch.isfinite(total)) and float(logs["loss_f"]) == 0.0
    total.backward()
    grads = [p.grad for p in matcher.loftr.backbone.parameters() if p.grad is not None]
    assert grads and all(bool(torch.isfinite(g).all()) for g in grads)
    with pytest.raises(ValueError, match="hw0_c"):
        matcher.forward_train(small, dict(sup, hw0_c=(11, 16)))
