"""The IHLS iteration loop (see :mod:`twoview.ops.ihls`), one for every backward mode.

Each step builds Gamma(f) = A^T diag(w(A f)) A from the row set (dense or Kronecker, see
:mod:`twoview.ops._ihls_rows`), tests the relative KKT residual, and moves to the smallest
eigenvector of Gamma. Finished pairs are written out and dropped from the working set once
they make up a quarter of it, so a batch costs about its mean iteration count, not its
maximum. With autograd recording (the unrolled mode) the same steps build the graph: the
outputs are written with differentiable index assignments.
"""

from __future__ import annotations

import torch
from torch import Tensor

from twoview.ops._ihls_robust import RobustWeight, relative_kkt
from twoview.ops._ihls_rows import DenseGram, KroneckerGram


def u_min(gram: Tensor) -> Tensor:
    """Eigenvector of the smallest eigenvalue of a (B, d, d) symmetric matrix, (B, d)."""
    return torch.linalg.eigh(gram)[1][..., 0]


class FinishedPairs:
    """Per-pair outputs of the compacting loop, written as each pair finishes.

    Args:
        f_init: (B, d) start (also the output of a pair that never runs).
    """

    def __init__(self, f_init: Tensor) -> None:
        batch, dim = f_init.shape
        device = f_init.device
        self.f = f_init.clone()
        self.gram = f_init.new_zeros(batch, dim, dim)
        self.iterations = torch.zeros(batch, dtype=torch.int64, device=device)
        self.kkt = torch.full((batch,), float("inf"), dtype=torch.float64, device=device)
        self.active = torch.ones(batch, dtype=torch.bool, device=device)

    def retire(self, done: Tensor, idx: Tensor, f: Tensor, gram: Tensor, kkt: Tensor,
               iterations: Tensor, tol: float) -> None:
        """Write the working-set pairs where ``done`` (W,) is True; ``idx`` (W,) maps the
        working set to the batch. ``active`` stays True where the pair did not converge."""
        out = idx[done]
        self.f[out], self.gram[out] = f[done], gram[done]
        self.kkt[out], self.iterations[out] = kkt[done], iterations[done]
        self.active[out] = kkt[done] > tol

    def result(self) -> tuple[Tensor, Tensor, Tensor, Tensor, Tensor]:
        """f (B, d), Gamma(f) (B, d, d), iterations (B,), active (B,), kkt (B,)."""
        return self.f, self.gram, self.iterations, self.active, self.kkt

    def advance(
        self, step: int, max_iters: int, tol: float, running: Tensor, all_running: bool,
        idx: Tensor, f: Tensor, gram: Tensor, kkt: Tensor, iterations: Tensor,
    ) -> tuple[Tensor, bool, Tensor | None, bool]:
        """Retire the working-set pairs that finish at this step (converged, or out of steps).

        ``running`` (W,) marks the pairs of the working set still iterating (all of them
        when ``all_running``).

        Returns:
            running, all_running: the updated flags.
            keep: None, or the (W,) bool mask the caller compacts its working state to, once
                finished pairs make up a quarter of the set (``running`` is then all True).
            finished: every pair is done; the loop stops.
        """
        if step == max_iters:
            done = running
        else:
            done = kkt <= tol if all_running else running & (kkt <= tol)
        if not bool(done.any()):
            return running, all_running, None, False
        self.retire(done, idx, f, gram, kkt, iterations, tol)
        running = running & ~done
        n_running = int(running.sum())
        if n_running == 0:
            return running, False, None, True
        if n_running > 0.75 * running.numel():
            return running, False, None, False
        return torch.ones(n_running, dtype=torch.bool, device=running.device), True, running, False


def iterate(
    rows: DenseGram | KroneckerGram, weigh: RobustWeight, f_init: Tensor, max_iters: int,
    tol: float,
) -> tuple[Tensor, Tensor, Tensor, Tensor, Tensor]:
    """Reweighting steps from ``f_init`` until each pair converges or runs out of steps.

    Args:
        rows: the row set (dense or Kronecker), subset along with the working set.
        weigh: the robust weight of the batch.
        f_init: (B, d) float64 unit start.
        max_iters: maximum number of steps; tol: threshold on the relative KKT residual.

    Returns:
        f (B, d), Gamma(f) (B, d, d), iterations (B,), active (B,) (True where max_iters
        was hit), kkt (B,).
    """
    batch = f_init.shape[0]
    device = f_init.device
    outputs = FinishedPairs(f_init)
    idx = torch.arange(batch, device=device)
    f_w = f_init
    weights = weigh(rows.residual(f_w))
    it_w = torch.zeros(batch, dtype=torch.int64, device=device)
    running = torch.ones(batch, dtype=torch.bool, device=device)  # within the working set
    all_running = True  # lets the common case skip the masking ops
    for step in range(max_iters + 1):
        gram = rows.gram(weights)
        with torch.no_grad():
            kkt_w = relative_kkt(gram.detach(), f_w.detach())
        running, all_running, keep, finished = outputs.advance(
            step, max_iters, tol, running, all_running, idx, f_w, gram, kkt_w, it_w)
        if finished:
            break
        if keep is not None:
            rows, weigh = rows.subset(keep), weigh.subset(keep)
            f_w, gram, idx, it_w = f_w[keep], gram[keep], idx[keep], it_w[keep]
        f_mm = u_min(gram)
        f_w = torch.where((f_mm * f_w).sum(-1, keepdim=True).detach() < 0, -f_mm, f_mm)
        weights = weigh(rows.residual(f_w))
        # pairs that finished but are still in the working set keep iterating harmlessly:
        # their outputs were written when they finished
        it_w += 1 if all_running else running
    return outputs.result()
