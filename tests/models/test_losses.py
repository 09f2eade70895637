"""Tests of twoview.losses (TwoViewLoss and the angle helpers), and an overfit-one-batch run."""

from __future__ import annotations

import math
import statistics

import pytest
import torch

from twoview.data import SyntheticTwoView, collate_pairs
from twoview.geometry import fundamental_from_essential, sampson_distance, skew
from twoview.losses import TwoViewLoss, rotation_angle, vector_angle
from twoview.models import INIT_CHANNELS, REF_CHANNELS, GeometryHead, IHLSSolver, WeightNet

pytestmark = pytest.mark.usefixtures("one_thread")


def _batch(num: int, **overrides) -> dict:
    ds = SyntheticTwoView("train", num_pairs=num, **overrides)
    return collate_pairs([ds[i] for i in range(num)])


@pytest.fixture(scope="module")
def batch() -> dict:
    return _batch(3, num_matches=(64, 96), max_matches=96)


def _f_gt64(b: dict) -> torch.Tensor:
    """Exact float64 F = K1^-T [t]x R K0^-1 from T_0to1 (E with two equal singular values)."""
    T = b["T_0to1"].double()
    E = skew(T[:, :3, 3]) @ T[:, :3, :3]
    return fundamental_from_essential(E, b["K0"].double(), b["K1"].double())


def _rotz(angle: float) -> torch.Tensor:
    c, s = math.cos(angle), math.sin(angle)
    return torch.tensor([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]], dtype=torch.float64)


class TestAngles:
    def test_values_match_arccos(self):
        torch.manual_seed(0)
        a, b = torch.randn(5, 3, dtype=torch.float64), torch.randn(5, 3, dtype=torch.float64)
        cos = (a * b).sum(-1) / (a.norm(dim=-1) * b.norm(dim=-1))
        torch.testing.assert_close(vector_angle(a, b), torch.arccos(cos))
        angles = [0.0, 0.3, 2.0, math.pi]
        R = torch.stack([_rotz(x) for x in angles])
        torch.testing.assert_close(rotation_angle(R, torch.eye(3).double().expand(4, 3, 3)),
                                   torch.tensor(angles, dtype=torch.float64))  # fmt: skip

    def test_gradients_finite_at_zero_and_pi(self):
        a = torch.tensor([[1.0, 2.0, 3.0], [1.0, 2.0, 3.0]], dtype=torch.float64)
        b = torch.stack([a[0], -a[1]]).requires_grad_(True)
        vector_angle(a, b).sum().backward()
        assert bool(torch.isfinite(b.grad).all())
        R = torch.stack([_rotz(0.0), _rotz(math.pi)]).requires_grad_(True)
        rotation_angle(R, torch.eye(3, dtype=torch.float64).expand(2, 3, 3)).sum().backward()
        assert bool(torch.isfinite(R.grad).all())


class TestTwoViewLoss:
    """The paper's L_twg: the inlier BCE off (lambda_cls=0; the default, 1, adds it)."""

    def test_the_default_adds_the_inlier_bce(self, batch):
        assert TwoViewLoss().lambda_cls == 1.0
        with pytest.raises(ValueError, match="weights: required"):
            TwoViewLoss()([batch["F_gt"]], batch)

    def test_zero_at_ground_truth(self, batch):
        loss = TwoViewLoss(lambda_cls=0.0)
        total, logs = loss([_f_gt64(batch), batch["F_gt"]], batch)
        assert float(total.detach()) < 1e-6
        assert float(logs["loss/epi"]) < 1e-6
        assert set(logs) >= {"loss/total", "loss/pose", "loss/epi", "n_bad_pairs",
                             "frac_converged", "loss/twg_m0", "loss/twg_m1"}  # fmt: skip
        assert float(logs["n_bad_pairs"]) == 0 and float(logs["frac_converged"]) == 1

    def test_positive_when_perturbed_and_epi_definition(self, batch):
        torch.manual_seed(1)
        F = _f_gt64(batch)
        F = F + 1e-3 * F.abs().amax((-2, -1), keepdim=True) * torch.randn_like(F)
        clamp = 5.0
        total, logs = TwoViewLoss(lambda_epi=1e-3, epi_clamp=clamp, lambda_cls=0.0)([F], batch)
        assert float(logs["loss/pose"]) > 1e-3
        d2 = sampson_distance(batch["x0_gt"].double(), batch["x1_gt"].double(), F, squared=True)
        epi = d2.clamp_max(clamp**2).mean(-1).mean()
        torch.testing.assert_close(logs["loss/epi"], epi)
        torch.testing.assert_close(logs["loss/total"], logs["loss/pose"] + 1e-3 * epi)
        assert float(total.detach()) > 1e-3

    def test_finite_gradient_at_exact_ground_truth(self, batch):
        F = _f_gt64(batch).requires_grad_(True)
        total, _ = TwoViewLoss(lambda_cls=0.0)([F], batch)
        total.backward()
        assert bool(torch.isfinite(F.grad).all())

    def test_gradient_matches_finite_differences(self, batch):
        torch.manual_seed(3)
        F = _f_gt64(batch) * (1 + 0.01 * torch.randn(3, 3, 3, dtype=torch.float64))
        F.requires_grad_(True)
        loss = TwoViewLoss(lambda_cls=0.0)
        (g,) = torch.autograd.grad(loss([F], batch)[0], F)
        direction = F.detach() * torch.randn_like(F)  # relative perturbation of every entry
        h = 1e-6
        plus = float(loss([F.detach() + h * direction], batch)[0])
        minus = float(loss([F.detach() - h * direction], batch)[0])
        assert (plus - minus) / (2 * h) == pytest.approx(float((g * direction).sum()), rel=1e-4)

    def test_bad_pairs_are_masked_and_counted(self, batch):
        loss = TwoViewLoss(lambda_cls=0.0)
        torch.manual_seed(2)
        F = _f_gt64(batch) * (1 + 0.01 * torch.randn(3, 3, 3, dtype=torch.float64))
        F_nan = F.clone()
        F_nan[1, 0, 0] = float("nan")
        F_nan.requires_grad_(True)
        valid = torch.tensor([True, True, False])
        total, logs = loss([F_nan, F_nan * 2], batch, valid)
        assert bool(torch.isfinite(total))
        assert float(logs["n_bad_pairs"]) == 2
        assert float(logs["frac_converged"]) == pytest.approx(2 / 3)
        sub = {k: v[:1] for k, v in batch.items() if torch.is_tensor(v)}
        ref, _ = loss([F[:1], 2 * F[:1]], sub)
        torch.testing.assert_close(total, ref)
        total.backward()
        assert bool(torch.isfinite(F_nan.grad).all())
        assert bool((F_nan.grad[1:] == 0).all()) and float(F_nan.grad[0].abs().sum()) > 0

    def test_all_bad_gives_graph_connected_zero(self, batch):
        F = torch.full((3, 3, 3), float("nan"), dtype=torch.float64, requires_grad=True)
        total, logs = TwoViewLoss(lambda_cls=0.0)([F], batch, torch.tensor([True, False, True]))
        assert float(total.detach()) == 0.0 and total.requires_grad
        assert float(logs["n_bad_pairs"]) == 3
        total.backward()
        assert bool((F.grad == 0).all())

    def test_guards(self, batch):
        loss = TwoViewLoss(lambda_cls=0.0)
        with pytest.raises(ValueError, match="F_list"):
            loss([], batch)
        with pytest.raises(ValueError, match="valid"):
            loss([batch["F_gt"]], batch, torch.ones(2, dtype=torch.bool))
        with pytest.raises(ValueError, match="T_0to1"):
            loss([batch["F_gt"]], {k: v for k, v in batch.items() if k != "T_0to1"})


def test_overfit_one_batch():
    """GeometryHead + TwoViewLoss overfit 4 pairs (N = 128, 40-60 % mixed outliers).

    Adam lr 1e-3, 60 steps, M = 2, IHLS warm-started from F_{m-1} (500 iterations max).
    Measured (seeds 0..3 of the nets): the first loss / the mean of the last 5 losses was
    9.4, 9.4, 9.4 and 4.1 (9.4 for the seed used here); with the least-squares start
    (warm_start=False) it was 2.1 to 9.4. The test asserts a factor of at least 3.
    """
    b = _batch(4, num_matches=(128, 128), outlier_ratio=(0.4, 0.6))
    torch.manual_seed(0)
    head = GeometryHead(
        WeightNet(INIT_CHANNELS, (32,) * 3),
        WeightNet(REF_CHANNELS, (32,) * 3),
        IHLSSolver(max_iters=500, warm_start=True),
        iterations=2,
        residual_clamp=10.0,
    )
    loss = TwoViewLoss(lambda_cls=0.0)
    opt = torch.optim.Adam(head.parameters(), lr=1e-3)
    history = []
    for _ in range(60):
        out = head(b["x0"], b["x1"], b["tau"], b["mask"], b["K0"], b["K1"])
        total, logs = loss(out["F"], b, out["converged"])
        opt.zero_grad()
        total.backward()
        opt.step()
        history.append(float(total.detach()))
        assert math.isfinite(history[-1])
    factor = history[0] / statistics.mean(history[-5:])
    assert factor >= 3.0, f"loss fell only {factor:.2f}x: {history[0]:.3f} -> {history[-5:]}"
