"""Synthetic homogeneous problems for the IHLS tests and benchmarks (numpy only)."""

from __future__ import annotations

import numpy as np
import torch


def _rotation(rng: np.random.Generator, max_deg: float) -> np.ndarray:
    axis = rng.normal(size=3)
    axis /= np.linalg.norm(axis)
    angle = np.deg2rad(rng.uniform(5, max_deg))
    k = np.array([[0, -axis[2], axis[1]], [axis[2], 0, -axis[0]], [-axis[1], axis[0], 0]])
    return np.eye(3) + np.sin(angle) * k + (1 - np.cos(angle)) * k @ k


def two_view_problem(
    rng: np.random.Generator, n: int, outlier_ratio: float, noise: float
) -> dict[str, np.ndarray]:
    """Matches in K-normalised coordinates of a random scene with gross outliers.

    Returns x0, x1 (n, 2), E (3, 3) unit Frobenius norm with x1^T E x0 = 0, inlier (n,).
    Coordinates are O(1), which keeps the design matrix well conditioned.
    """
    R = _rotation(rng, 30.0)
    t = rng.normal(size=3)
    t /= np.linalg.norm(t)
    X0 = np.c_[rng.uniform(-1.5, 1.5, (n, 2)), rng.uniform(3, 6, n)]
    X1 = X0 @ R.T + t
    x0 = X0[:, :2] / X0[:, 2:]
    x1 = X1[:, :2] / X1[:, 2:]
    x0 = x0 + noise * rng.normal(size=x0.shape)
    x1 = x1 + noise * rng.normal(size=x1.shape)
    n_out = int(round(outlier_ratio * n))
    inlier = np.ones(n, dtype=bool)
    out_idx = rng.choice(n, n_out, replace=False)
    inlier[out_idx] = False
    x1[out_idx] = rng.uniform(-0.6, 0.6, (n_out, 2))
    tx = np.array([[0, -t[2], t[1]], [t[2], 0, -t[0]], [-t[1], t[0], 0]])
    E = tx @ R
    return {"x0": x0, "x1": x1, "E": E / np.linalg.norm(E), "inlier": inlier}


def design_rows(x0: np.ndarray, x1: np.ndarray) -> np.ndarray:
    """Rows kron(x1_h, x0_h), shape (n, 9)."""
    h0 = np.c_[x0, np.ones(len(x0))]
    h1 = np.c_[x1, np.ones(len(x1))]
    return (h1[:, :, None] * h0[:, None, :]).reshape(len(x0), 9)


def sampson(x0: np.ndarray, x1: np.ndarray, F: np.ndarray) -> np.ndarray:
    """Sampson distance (not squared) in the units of the coordinates, shape (n,)."""
    h0 = np.c_[x0, np.ones(len(x0))]
    h1 = np.c_[x1, np.ones(len(x1))]
    Fx0 = h0 @ F.T
    Ftx1 = h1 @ F
    num = np.abs((h1 * Fx0).sum(1))
    den = np.sqrt(Fx0[:, 0] ** 2 + Fx0[:, 1] ** 2 + Ftx1[:, 0] ** 2 + Ftx1[:, 1] ** 2)
    return num / den


def hartley(x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Centroid to 0, mean distance sqrt(2); returns (x_n (n, 2), T (3, 3))."""
    c = x.mean(0)
    s = np.sqrt(2) / np.linalg.norm(x - c, axis=1).mean()
    return (x - c) * s, np.array([[s, 0, -s * c[0]], [0, s, -s * c[1]], [0, 0, 1.0]])


def batch_problem(
    seed: int, batch: int, n: int, outlier_ratio: float, noise: float
) -> tuple[torch.Tensor, list[dict[str, np.ndarray]]]:
    """(B, n, 9) float64 Hartley-normalised design matrices and the per-pair problems.

    Each problem also holds T0, T1 and ``E_n`` = T1^-T E T0^-1, the truth in the
    normalised frame (unit Frobenius norm).
    """
    rng = np.random.default_rng(seed)
    problems = [two_view_problem(rng, n, outlier_ratio, noise) for _ in range(batch)]
    rows = []
    for pr in problems:
        x0n, pr["T0"] = hartley(pr["x0"])
        x1n, pr["T1"] = hartley(pr["x1"])
        e_n = np.linalg.inv(pr["T1"]).T @ pr["E"] @ np.linalg.inv(pr["T0"])
        pr["E_n"] = e_n / np.linalg.norm(e_n)
        rows.append(design_rows(x0n, x1n))
    return torch.from_numpy(np.stack(rows)), problems


def inlier_sampson(problem: dict[str, np.ndarray], f_normalised: np.ndarray) -> float:
    """Median Sampson distance of the inliers for a solution in the normalised frame."""
    F = problem["T1"].T @ f_normalised.reshape(3, 3) @ problem["T0"]
    inl = problem["inlier"]
    return float(np.median(sampson(problem["x0"][inl], problem["x1"][inl], F)))


def objective(A: torch.Tensor, f: torch.Tensor, p: float, eps: float) -> torch.Tensor:
    """sum_n ((A f)_n^2 + eps)^(p/2) per pair, (B,)."""
    r = (A @ f.double()[..., None])[..., 0]
    return ((r.square() + eps) ** (p / 2)).sum(-1)


def epipolar_points(seed: int, batch: int, n: int, ratio: float, noise: float):
    """Hartley-normalised (B, n, 2) float64 points x0, x1 of ``two_view_problem`` pairs."""
    rng = np.random.default_rng(seed)
    problems = [two_view_problem(rng, n, ratio, noise) for _ in range(batch)]
    x0 = torch.from_numpy(np.stack([hartley(pr["x0"])[0] for pr in problems]))
    x1 = torch.from_numpy(np.stack([hartley(pr["x1"])[0] for pr in problems]))
    return x0, x1


# stopping rule of the "run to convergence" comparisons (structured vs dense Gram)
TIGHT = {"max_iters": 20000, "tol": 1e-13}
# stopping rule of the gradient and degenerate-pair tests of test_ihls.py
CONVERGED = {"max_iters": 5000, "tol": 1e-14}
# problems of the structured-Gram comparisons
CASES = [  # seed, batch, n, outlier ratio, noise, p, eps
    (0, 8, 200, 0.2, 1e-3, 0.5, 1e-6),
    (1, 6, 300, 0.3, 1e-2, 0.5, 1e-4),
    (2, 8, 200, 0.2, 1e-3, 1.0, 1e-6),
    (4, 8, 100, 0.1, 1e-2, 0.25, 1e-4),
]
