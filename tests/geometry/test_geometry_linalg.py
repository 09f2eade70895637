"""skew, project_rank2 and the private spectral helpers (smallest eigenvector, polar)."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from torch.autograd import gradcheck

from twoview.geometry import project_rank2, skew
from twoview.geometry.linalg import _polar_so3, _smallest_eigenvector

f64 = torch.float64


def _with_singular_values(s: list[float], seed: int = 0) -> torch.Tensor:
    """(1, 3, 3) float64 matrix U diag(s) V^T with random orthogonal U, V."""
    g = torch.Generator().manual_seed(seed)
    U = torch.linalg.qr(torch.randn(3, 3, generator=g, dtype=f64))[0]
    V = torch.linalg.qr(torch.randn(3, 3, generator=g, dtype=f64))[0]
    return (U @ torch.diag(torch.tensor(s, dtype=f64)) @ V.T)[None]


class TestSkew:
    @pytest.mark.parametrize("batch", [1, 4])
    def test_cross_product(self, batch: int) -> None:
        v, w = torch.randn(2, batch, 3, dtype=f64)
        S = skew(v)
        assert S.shape == (batch, 3, 3)
        torch.testing.assert_close((S @ w[..., None])[..., 0], torch.linalg.cross(v, w))
        torch.testing.assert_close(S, -S.mT)

    def test_bad_shape(self) -> None:
        with pytest.raises(ValueError, match="v: expected shape"):
            skew(torch.zeros(2, 4))


class TestProjectRank2:
    def test_smoke(self) -> None:
        assert project_rank2(torch.randn(1, 3, 3)).shape == (1, 3, 3)

    @pytest.mark.parametrize("batch", [1, 3])
    @pytest.mark.parametrize("dtype", [torch.float32, f64])
    def test_shape_dtype(self, batch: int, dtype: torch.dtype) -> None:
        P = project_rank2(torch.randn(batch, 3, 3, dtype=dtype))
        assert P.shape == (batch, 3, 3) and P.dtype == dtype

    def test_nearest_rank2(self) -> None:
        F = torch.randn(5, 3, 3, dtype=f64)
        P = project_rank2(F)
        U, S, Vh = np.linalg.svd(F.numpy())
        S[:, 2] = 0
        expected = U @ (S[:, :, None] * Vh)
        np.testing.assert_allclose(P.numpy(), expected, atol=1e-12)
        sv = torch.linalg.svdvals(P)
        assert sv[:, 2].abs().max() < 1e-12
        assert torch.linalg.det(P).abs().max() < 1e-12
        # Nearest: no random rank-2 perturbation of P is closer to F.
        for _ in range(20):
            Q = project_rank2(P + 1e-2 * torch.randn_like(P))
            assert ((Q - F).norm(dim=(1, 2)) >= (P - F).norm(dim=(1, 2)) - 1e-12).all()
        torch.testing.assert_close(project_rank2(P), P)

    def test_gradcheck_generic(self) -> None:
        F = torch.randn(2, 3, 3, dtype=f64, requires_grad=True)
        assert gradcheck(project_rank2, (F,))

    def test_gradcheck_equal_top_singular_values(self) -> None:
        # sigma_1 == sigma_2 exactly: plain SVD backward divides by zero here.
        F = _with_singular_values([1.0, 1.0, 0.3]).requires_grad_()
        assert gradcheck(project_rank2, (F,))
        E = _with_singular_values([1.0, 1.0, 0.0], seed=1).requires_grad_()
        assert gradcheck(project_rank2, (E,))

    def test_gradient_finite_when_not_differentiable(self) -> None:
        # sigma_2 == sigma_3: the projection has no derivative, the gradient must stay finite.
        F = _with_singular_values([2.0, 0.5, 0.5]).requires_grad_()
        (project_rank2(F) * torch.randn(1, 3, 3, dtype=f64)).sum().backward()
        assert torch.isfinite(F.grad).all()
        Z = torch.zeros(1, 3, 3, dtype=f64, requires_grad=True)
        project_rank2(Z).sum().backward()
        assert torch.isfinite(Z.grad).all()

    def test_bad_shape(self) -> None:
        with pytest.raises(ValueError, match=r"F: expected shape \(B, 3, 3\), got \(3, 3\)"):
            project_rank2(torch.zeros(3, 3))


class TestSmallestEigenvector:
    def test_value(self) -> None:
        X = torch.randn(3, 20, 9, dtype=f64)
        A = X.mT @ X
        v = _smallest_eigenvector(A)
        lam = torch.linalg.eigvalsh(A)[:, 0]
        torch.testing.assert_close(A @ v[..., None], lam[:, None, None] * v[..., None])
        idx = v.abs().argmax(-1, keepdim=True)
        assert (v.gather(-1, idx) > 0).all()

    def test_gradcheck_repeated_upper_eigenvalues(self) -> None:
        # E E^T of an essential matrix has eigenvalues (0, 1, 1).
        Q = torch.linalg.qr(torch.randn(3, 3, dtype=f64))[0]
        A = (Q @ torch.diag(torch.tensor([0.0, 1.0, 1.0], dtype=f64)) @ Q.T)[None]

        def fn(a: torch.Tensor) -> torch.Tensor:
            return _smallest_eigenvector(0.5 * (a + a.mT))

        assert gradcheck(fn, (A.requires_grad_(),))


class TestPolarSO3:
    def test_value_and_gradcheck(self) -> None:
        M = torch.randn(2, 3, 3, dtype=f64) + 3 * torch.eye(3, dtype=f64)
        Q = _polar_so3(M)
        torch.testing.assert_close(Q.mT @ Q, torch.eye(3, dtype=f64).expand(2, 3, 3))
        torch.testing.assert_close(torch.linalg.det(Q), torch.ones(2, dtype=f64))
        assert gradcheck(_polar_so3, (M.requires_grad_(),))

    def test_gradcheck_at_rotation(self) -> None:
        # All singular values equal: the backward only divides by sigma_i + sigma_j.
        R = torch.linalg.matrix_exp(skew(torch.tensor([[0.3, -0.2, 0.5]], dtype=f64)))
        torch.testing.assert_close(_polar_so3(R), R)
        assert gradcheck(_polar_so3, (R.requires_grad_(),))
