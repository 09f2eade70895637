"""Tests of twoview.models.solver (IHLSSolver) and twoview.models.head (GeometryHead)."""

from __future__ import annotations

import pytest
import torch

from twoview.data import SyntheticTwoView, collate_pairs
from twoview.geometry import design_matrix, normalize_points
from twoview.losses import TwoViewLoss
from twoview.models import INIT_CHANNELS, REF_CHANNELS, GeometryHead, IHLSSolver, WeightNet

pytestmark = pytest.mark.usefixtures("one_thread")


def _batch(num: int, **overrides) -> dict:
    ds = SyntheticTwoView("train", num_pairs=num, **overrides)
    return collate_pairs([ds[i] for i in range(num)])


@pytest.fixture(scope="module")
def batch() -> dict:
    """3 pairs, 64..128 matches (padded to 128), 0..80 % outliers."""
    return _batch(3, num_matches=(64, 128), max_matches=128)


def _head(iterations: int = 2, mode: str = "fundamental", width: int = 16, **solver_kw):
    torch.manual_seed(0)
    solver = IHLSSolver(**{"max_iters": 500, **solver_kw})
    return GeometryHead(
        WeightNet(INIT_CHANNELS, (width,) * 2),
        WeightNet(REF_CHANNELS, (width,) * 2),
        solver,
        iterations=iterations,
        mode=mode,
    )


def _run(head: GeometryHead, b: dict) -> dict:
    return head(b["x0"], b["x1"], b["tau"], b["mask"], b["K0"], b["K1"])


def _unit(F: torch.Tensor) -> torch.Tensor:
    F = F / F.flatten(-2).norm(dim=-1)[:, None, None]
    idx = F.flatten(-2).abs().argmax(-1, keepdim=True)
    return F * F.flatten(-2).gather(-1, idx).sign()[:, :, None]


class TestIHLSSolver:
    def _problem(self, batch: dict) -> torch.Tensor:
        mask = batch["mask"].double()
        x0n, _ = normalize_points(batch["x0"].double(), mask)
        x1n, _ = normalize_points(batch["x1"].double(), mask)
        return design_matrix(x0n, x1n) * mask[..., None]

    def test_fixed_parameters(self, batch):
        solver = IHLSSolver(p=0.7, eps=1e-5)
        assert list(solver.parameters()) == [] and solver.state_dict() == {}
        assert float(solver.p) == pytest.approx(0.7) and float(solver.eps) == pytest.approx(1e-5)
        res = solver(self._problem(batch))
        assert res.f.shape == (3, 9) and res.converged.shape == (3,)

    def test_learned_p_eps_get_gradients(self, batch):
        solver = IHLSSolver(p=0.5, eps=1e-4, learn_p=True, learn_eps=True, max_iters=500)
        assert float(solver.p.detach()) == pytest.approx(0.5)
        assert float(solver.eps.detach()) == pytest.approx(1e-4)
        assert {n for n, _ in solver.named_parameters()} == {"p_logit", "log_eps"}
        res = solver(self._problem(batch))
        assert bool(res.converged.all())
        torch.manual_seed(0)
        (res.f * torch.randn_like(res.f)).sum().backward()
        for param in (solver.p_logit, solver.log_eps):
            assert param.grad is not None and bool(torch.isfinite(param.grad))
            assert float(param.grad.abs()) > 0

    @pytest.mark.parametrize(
        "kwargs, name",
        [({"p": 0.0}, "p"), ({"p": 2.0, "learn_p": True}, "p"), ({"eps": 0.0}, "eps"),
         ({"backward": "bptt"}, "backward"), ({"max_iters": -1}, "max_iters")],
    )  # fmt: skip
    def test_invalid_arguments(self, kwargs, name):
        with pytest.raises(ValueError, match=name):
            IHLSSolver(**kwargs)


class TestGeometryHead:
    @pytest.mark.parametrize("mode", ["fundamental", "essential"])
    @pytest.mark.parametrize("iterations", [0, 1, 2])
    def test_output_contract(self, batch, mode, iterations):
        out = _run(_head(iterations, mode), batch)
        b, n = batch["mask"].shape
        assert len(out["F"]) == len(out["weights"]) == iterations + 1
        for F, w in zip(out["F"], out["weights"], strict=True):
            assert F.shape == (b, 3, 3) and F.dtype == torch.float32
            torch.testing.assert_close(F.flatten(-2).norm(dim=-1), torch.ones(b))
            assert w.shape == (b, n) and bool((w[~batch["mask"]] == 0).all())
            assert bool(((w[batch["mask"]] > 0) & (w[batch["mask"]] < 1)).all())
        for key, dtype in (("iterations", torch.int64), ("kkt_residual", torch.float64),
                           ("degenerate", torch.bool)):  # fmt: skip
            assert out[key].shape == (b, iterations) and out[key].dtype == dtype
        assert out["converged"].shape == (b,) and out["converged"].dtype == torch.bool
        if iterations == 0:
            assert bool(out["converged"].all())
        if mode == "fundamental":
            assert out["E"] is None
        else:
            assert len(out["E"]) == iterations + 1
            for E, F in zip(out["E"], out["F"], strict=True):
                F_from_E = torch.linalg.inv(batch["K1"]).mT @ E @ torch.linalg.inv(batch["K0"])
                torch.testing.assert_close(_unit(F_from_E), F, atol=1e-5, rtol=1e-4)

    def test_refinement_fits_the_inliers(self):
        """On easy pairs even untrained nets + IHLS give sub-pixel epipolar error on GT matches."""
        from twoview.geometry import sampson_distance

        b = _batch(2, num_matches=(96, 96), outlier_ratio=(0.1, 0.2), noise_px=(0.5, 0.5))
        with torch.no_grad():
            out = _run(_head(2), b)
            d = sampson_distance(b["x0_gt"], b["x1_gt"], out["F"][-1])
        assert bool(out["converged"].all())
        assert float(d.median(-1).values.max()) < 1.0

    def test_padding_invariance(self, batch):
        head = _head(2).eval()
        padded = {k: batch[k] for k in ("x0", "x1", "tau", "mask", "K0", "K1")}
        for key in ("x0", "x1", "tau", "mask"):
            x = batch[key]
            padded[key] = torch.cat([x, torch.zeros_like(x[:, :40])], dim=1)
        with torch.no_grad():
            out, out_p = _run(head, batch), _run(head, padded)
        for F, F_p in zip(out["F"], out_p["F"], strict=True):
            torch.testing.assert_close(F_p, F, atol=1e-5, rtol=1e-4)

    def test_use_tau_false_ignores_tau(self, batch):
        head = _head(1)
        head.use_tau = False
        other = dict(batch, tau=torch.rand_like(batch["tau"]))
        with torch.no_grad():
            a, b = _run(head.eval(), batch), _run(head.eval(), other)
        torch.testing.assert_close(a["F"][-1], b["F"][-1])

    def test_warm_start(self, batch):
        out = _run(_head(2, warm_start=True), batch)
        assert len(out["F"]) == 3 and bool(torch.isfinite(out["F"][-1]).all())

    def test_guards(self, batch):
        head = _head(1, "essential")
        with pytest.raises(ValueError, match="K0"):
            head(batch["x0"], batch["x1"], batch["tau"], batch["mask"])
        with pytest.raises(ValueError, match="tau"):
            head(batch["x0"], batch["x1"], batch["tau"][..., :3], batch["mask"], batch["K0"],
                 batch["K1"])  # fmt: skip
        with pytest.raises(ValueError, match="g_ref"):
            GeometryHead(WeightNet(8, (4,)), WeightNet(8, (4,)), IHLSSolver())
        with pytest.raises(ValueError, match="iterations"):
            GeometryHead(WeightNet(8, (4,)), WeightNet(10, (4,)), IHLSSolver(), iterations=-1)


class TestGradients:
    @pytest.mark.parametrize("mode", ["fundamental", "essential"])
    def test_nets_get_gradients_through_implicit_ihls(self, mode):
        b = _batch(4, num_matches=(96, 128), max_matches=128)
        head = _head(2, mode)
        out = _run(head, b)
        assert bool(out["converged"].all())
        total, _ = TwoViewLoss(lambda_cls=0.0)(out["F"], b, out["converged"])
        total.backward()
        for name, param in head.named_parameters():
            assert param.grad is not None, name
            assert bool(torch.isfinite(param.grad).all()), name
        for net in (head.g_init, head.g_ref):
            assert sum(float(p.grad.abs().sum()) for p in net.parameters()) > 0

    def test_implicit_matches_unrolled_and_finite_differences(self):
        """Converged tiny problem in float64: d L(F_1) / d theta_ref by three methods."""
        b = _batch(2, num_matches=(64, 64), outlier_ratio=(0.1, 0.2))
        b = {k: v.double() if torch.is_tensor(v) and v.is_floating_point() else v
             for k, v in b.items()}  # fmt: skip
        loss = TwoViewLoss(lambda_epi=0.0, lambda_cls=0.0)
        grads = {}
        for backward in ("implicit", "unrolled"):
            head = _head(1, backward=backward, max_iters=3000, tol=1e-13).double().eval()
            out = _run(head, b)
            assert bool(out["converged"].all())
            loss([out["F"][1]], b)[0].backward()
            grads[backward] = head.g_ref.out.weight.grad[0, :, 0].clone()
        g_imp, g_unr = grads["implicit"], grads["unrolled"]
        assert float(g_imp.abs().max()) > 1e-6
        torch.testing.assert_close(g_imp, g_unr, atol=1e-7 * float(g_imp.abs().max()), rtol=1e-5)

        weight = head.g_ref.out.weight
        h = 1e-6
        for i in (0, 1):
            values = []
            for sign in (1.0, -1.0):
                with torch.no_grad():
                    weight[0, i, 0] += sign * h
                    values.append(float(loss([_run(head, b)["F"][1]], b)[0]))
                    weight[0, i, 0] -= sign * h
            fd = (values[0] - values[1]) / (2 * h)
            assert fd == pytest.approx(float(g_imp[i]), rel=1e-4, abs=1e-8)
