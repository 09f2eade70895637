"""Synthetic two-view scenes for the geometry tests (numpy only, no twoview code).

Helpers reach the tests through the ``geo`` fixture: sibling test folders have their own
conftest.py, so ``import conftest`` would be ambiguous.
"""

from __future__ import annotations

from types import SimpleNamespace

import numpy as np
import pytest
import torch

Scene = dict[str, np.ndarray]


def np_skew(v: np.ndarray) -> np.ndarray:
    return np.array([[0, -v[2], v[1]], [v[2], 0, -v[0]], [-v[1], v[0], 0]])


def random_rotation(rng: np.random.Generator, max_deg: float = 30.0) -> np.ndarray:
    axis = rng.normal(size=3)
    axis /= np.linalg.norm(axis)
    angle = np.deg2rad(rng.uniform(5.0, max_deg))
    k = np_skew(axis)
    return np.eye(3) + np.sin(angle) * k + (1 - np.cos(angle)) * k @ k


def random_intrinsics(rng: np.random.Generator) -> np.ndarray:
    fx = rng.uniform(500, 800)
    fy = fx * rng.uniform(0.97, 1.03)
    cx, cy = rng.uniform(300, 340), rng.uniform(220, 260)
    return np.array([[fx, 0.0, cx], [0.0, fy, cy], [0.0, 0.0, 1.0]])


def make_scene(
    seed: int,
    n: int = 50,
    *,
    noise_px: float = 0.0,
    outlier_frac: float = 0.0,
    max_deg: float = 30.0,
) -> Scene:
    """Random calibrated pair with points in front of both cameras.

    Returns numpy float64 arrays: R (3, 3), t (3,) unit, K0, K1 (3, 3), E = [t]_x R,
    F = K1^-T E K0^-1 (both unit Frobenius norm, largest-|.| entry positive),
    X0 (n, 3) points in camera 0, x0, x1 (n, 2) pixels (noisy / with outliers),
    x0n, x1n (n, 2) noise-free K-normalised coordinates, inlier (n,) bool.
    """
    rng = np.random.default_rng(seed)
    R = random_rotation(rng, max_deg)
    t = rng.normal(size=3)
    t /= np.linalg.norm(t)
    K0, K1 = random_intrinsics(rng), random_intrinsics(rng)
    X0 = np.empty((0, 3))
    while len(X0) < n:
        cand = np.c_[rng.uniform(-2, 2, (4 * n, 2)), rng.uniform(4, 8, 4 * n)]
        z1 = (cand @ R.T + t)[:, 2]
        X0 = np.concatenate([X0, cand[z1 > 1.0]])[:n]
    X1 = X0 @ R.T + t
    x0n = X0[:, :2] / X0[:, 2:]
    x1n = X1[:, :2] / X1[:, 2:]
    x0 = x0n @ K0[:2, :2].T + K0[:2, 2]
    x1 = x1n @ K1[:2, :2].T + K1[:2, 2]
    x0 = x0 + noise_px * rng.normal(size=x0.shape)
    x1 = x1 + noise_px * rng.normal(size=x1.shape)
    inlier = np.ones(n, dtype=bool)
    n_out = int(round(outlier_frac * n))
    if n_out:
        idx = rng.choice(n, n_out, replace=False)
        inlier[idx] = False
        x1[idx] = rng.uniform([0, 0], [640, 480], (n_out, 2))
    E = np_skew(t) @ R
    F = np.linalg.inv(K1).T @ E @ np.linalg.inv(K0)
    return {
        "R": R, "t": t, "K0": K0, "K1": K1, "E": unit_sign(E), "F": unit_sign(F),
        "X0": X0, "x0": x0, "x1": x1, "x0n": x0n, "x1n": x1n, "inlier": inlier,
    }  # fmt: skip


def unit_sign(M: np.ndarray) -> np.ndarray:
    """Unit Frobenius norm, largest-|.| entry positive (the weighted_eight_point gauge)."""
    M = M / np.linalg.norm(M)
    return M * np.sign(M.flat[np.abs(M).argmax()])


def stack(scenes: list[Scene], key: str, dtype: torch.dtype = torch.float64) -> torch.Tensor:
    """Batch one field of several scenes into a (B, ...) tensor."""
    return torch.from_numpy(np.stack([s[key] for s in scenes])).to(dtype)


@pytest.fixture(scope="session")
def geo() -> SimpleNamespace:
    return SimpleNamespace(
        make_scene=make_scene, skew=np_skew, unit_sign=unit_sign, stack=stack,
        random_rotation=random_rotation,
    )  # fmt: skip


@pytest.fixture(autouse=True)
def _seed_torch() -> None:
    torch.manual_seed(0)
