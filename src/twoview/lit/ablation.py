"""What the ablation study measures besides the test AUCs (conf/ablation, issue #26).

* :class:`RunSummary`, a Lightning callback: the validation metrics of the epoch whose
  checkpoint is kept, the time and peak memory of a training step and the mean IHLS
  iterations per solve, written to ``run_summary.json`` and logged as ``cost/*``;
* :func:`head_gradients` and :func:`gradient_agreement`: the parameter gradients of a head's
  training loss on one batch, and how two of them agree (``benchmarks/grad_agreement.py``
  compares the implicit and the unrolled backwards with them).
"""

from __future__ import annotations

import json
import math
import statistics
import time
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import lightning as L
import torch
from torch import Tensor, nn

from twoview.errors import UsageError
from twoview.lit.memory import LiveTensorMemory

__all__ = ["RunSummary", "compare_backwards", "gradient_agreement", "head_gradients",
           "memory_steps_of"]

SOLVER_ITERS = "train/solver_iters"
"""What the geometry-head module logs per training step: the mean IHLS steps per solve."""


class RunSummary(L.Callback):
    """Validation metrics of the kept epoch and the cost of training, as one JSON file.

    Written at the end of training (rank zero), with the keys

    * ``monitor``, ``mode``, ``epoch``: the epoch whose ``monitor`` is best (the first of
      equal ones, as ``ModelCheckpoint`` keeps it), and ``val``: every ``val/*`` metric of
      that epoch (``val/auc@5``: the deployed estimator, ``val/head_auc@5``: the head's own
      F_M, i.e. the paper's pipeline); ``val_epochs``: those of every epoch;
    * ``cost``: ``step_ms`` (median wall time of a training step: forward, backward and
      optimizer, after ``warmup_steps``, the memory-measured steps left out), ``step_ms_mean``,
      ``timed_steps``, ``peak_mib`` (the largest peak over ``memory_steps`` steps of the
      tensors a step allocates: CUDA's counter, or on the CPU every ATen output, counted by
      :class:`~twoview.lit.memory.LiveTensorMemory`), ``memory_steps``, ``memory_counter``,
      ``train_solver_iters`` (the mean over steps of the logged ``train/solver_iters``;
      a solve that hits ``solver.max_iters`` counts that many) and ``device``.

    The ``cost/*`` values are logged to the trainer's loggers as well.

    Args:
        path: the JSON file to write.
        monitor: the validation metric that picks the epoch (the checkpoint's monitor).
        mode: "max" or "min", as the checkpoint's.
        warmup_steps: first training steps left out of the timing and the memory.
        memory_steps: training steps after the warm-up whose peak memory is measured,
            spread evenly over the run (:func:`memory_steps_of`); on the CPU the counter
            slows them, so they are not timed. On CUDA, where the counter is free, every
            step after the warm-up is measured and timed, and this count is not used.
    """

    def __init__(self, path: str | Path, monitor: str = "val/auc@5", mode: str = "max",
                 warmup_steps: int = 1, memory_steps: int = 2) -> None:
        super().__init__()
        if mode not in ("max", "min"):
            raise UsageError(f"RunSummary: mode must be 'max' or 'min', got {mode!r}")
        for name, value in (("warmup_steps", warmup_steps), ("memory_steps", memory_steps)):
            if isinstance(value, bool) or not isinstance(value, int) or value < 0:
                raise UsageError(f"RunSummary: {name} must be an integer >= 0, got {value!r}")
        self.path = Path(path)
        self.monitor, self.mode = monitor, mode
        self.warmup_steps, self.memory_steps = warmup_steps, memory_steps
        self.step_seconds: list[float] = []
        self.peak_bytes: list[int] = []
        self.solver_iters: list[float] = []
        self.val_epochs: list[dict[str, Any]] = []
        self._step = 0
        self._start = 0.0
        self._tracker: LiveTensorMemory | None = None
        self._cuda_base = 0
        self._device = "cpu"
        self._memory_at: set[int] = set(range(warmup_steps, warmup_steps + memory_steps))

    # ------------------------------------------------------------------ training steps
    def on_train_start(self, trainer: L.Trainer, pl_module: L.LightningModule) -> None:
        self._memory_at = memory_steps_of(self._total_batches(trainer), self.warmup_steps,
                                          self.memory_steps)

    @staticmethod
    def _total_batches(trainer: L.Trainer) -> int | None:
        try:
            total = float(trainer.estimated_stepping_batches)
        except Exception:  # no estimate: measure the first steps
            return None
        if not math.isfinite(total):
            return None
        return int(total) * max(int(trainer.accumulate_grad_batches), 1)

    def _measures_memory(self, cuda: bool) -> bool:
        if self._step < self.warmup_steps:
            return False
        return cuda or self._step in self._memory_at

    def on_train_batch_start(self, trainer: L.Trainer, pl_module: L.LightningModule,
                             batch: Any, batch_idx: int) -> None:
        device = pl_module.device
        self._device = str(device)
        cuda = device.type == "cuda"
        if cuda:
            torch.cuda.synchronize(device)
        if self._measures_memory(cuda):
            if cuda:
                torch.cuda.reset_peak_memory_stats(device)
                self._cuda_base = torch.cuda.memory_allocated(device)
            else:
                self._tracker = LiveTensorMemory()
                self._tracker.__enter__()
        self._start = time.perf_counter()

    def _close_tracker(self) -> int:
        tracker, self._tracker = self._tracker, None
        if tracker is None:
            return 0
        tracker.__exit__(None, None, None)
        return tracker.peak

    def on_train_batch_end(self, trainer: L.Trainer, pl_module: L.LightningModule,
                           outputs: Any, batch: Any, batch_idx: int) -> None:
        device = pl_module.device
        cuda = device.type == "cuda"
        if cuda:
            torch.cuda.synchronize(device)
        elapsed = time.perf_counter() - self._start
        if self._measures_memory(cuda):
            peak = (torch.cuda.max_memory_allocated(device) - self._cuda_base if cuda
                    else self._close_tracker())
            self.peak_bytes.append(int(peak))
        if self._step >= self.warmup_steps and (cuda or not self._measures_memory(cuda)):
            self.step_seconds.append(elapsed)
        iters = trainer.callback_metrics.get(SOLVER_ITERS)
        if iters is not None:
            self.solver_iters.append(float(iters))
        self._step += 1

    def on_exception(self, trainer: L.Trainer, pl_module: L.LightningModule,
                     exception: BaseException) -> None:
        self._close_tracker()  # never leave the counting mode pushed

    # ------------------------------------------------------------------ validation
    def on_validation_end(self, trainer: L.Trainer, pl_module: L.LightningModule) -> None:
        if trainer.sanity_checking:
            return
        metrics = {str(k): float(v) for k, v in trainer.callback_metrics.items()
                   if str(k).startswith("val/")}
        self.val_epochs.append({"epoch": int(trainer.current_epoch), "metrics": metrics})

    def best_epoch(self) -> dict[str, Any] | None:
        """The validation record whose ``monitor`` is best (the first of equal ones)."""
        best, best_value = None, None
        for record in self.val_epochs:
            value = record["metrics"].get(self.monitor)
            if value is None or math.isnan(value):
                continue
            if best_value is None or (value > best_value if self.mode == "max"
                                      else value < best_value):
                best, best_value = record, value
        return best

    # ------------------------------------------------------------------ output
    def summary(self) -> dict[str, Any]:
        """What :meth:`on_train_end` writes (see the class docstring)."""
        best = self.best_epoch()
        ms = [1e3 * s for s in self.step_seconds]
        cost = {
            "step_ms": statistics.median(ms) if ms else None,
            "step_ms_mean": statistics.fmean(ms) if ms else None,
            "timed_steps": len(ms),
            "peak_mib": max(self.peak_bytes) / 2**20 if self.peak_bytes else None,
            "memory_steps": len(self.peak_bytes),
            "memory_counter": ("torch.cuda.max_memory_allocated" if self._device.startswith(
                "cuda") else "live tensors (twoview.lit.memory.LiveTensorMemory)"),
            "train_solver_iters": (statistics.fmean(self.solver_iters) if self.solver_iters
                                   else None),
            "device": self._device,
        }
        return {"monitor": self.monitor, "mode": self.mode,
                "epoch": None if best is None else best["epoch"],
                "val": {} if best is None else best["metrics"],
                "val_epochs": self.val_epochs, "cost": cost}

    def on_train_end(self, trainer: L.Trainer, pl_module: L.LightningModule) -> None:
        self._close_tracker()
        if not trainer.is_global_zero:
            return
        summary = self.summary()
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self.path.write_text(json.dumps(summary, indent=2) + "\n")
        logged = {f"cost/{k}": float(v) for k, v in summary["cost"].items()
                  if k in ("step_ms", "peak_mib", "train_solver_iters") and v is not None}
        for logger in trainer.loggers:
            logger.log_metrics(logged, step=trainer.global_step)
            logger.save()


def memory_steps_of(total: int | None, warmup: int, count: int) -> set[int]:
    """The indices of the ``count`` training batches whose memory :class:`RunSummary`
    measures: evenly spaced over ``[warmup, total)`` (the first ones after the warm-up when
    ``total`` is None), the last one included."""
    if count <= 0:
        return set()
    if total is None or total - warmup <= count:
        return set(range(warmup, warmup + count))
    span = total - 1 - warmup
    return {warmup + round(i * span / max(count - 1, 1)) for i in range(count)}


# ---------------------------------------------------------------------- gradient agreement
def head_gradients(module: nn.Module, batch: Mapping[str, Any], seed: int = 0
                   ) -> tuple[dict[str, Tensor], dict[str, float]]:
    """The parameter gradients of a geometry-head module's training loss on one batch.

    The module runs as it is (train mode: the training forward), after
    ``torch.manual_seed(seed)`` so that two modules with equal weights draw the same
    random start hypotheses.

    Args:
        module: a :class:`~twoview.lit.GeometryHeadModule` (``module(batch)`` gives the
            head's output, ``module.loss`` the loss).
        batch: a collated training batch (``x0``, ``x1``, ``tau``, ``mask`` (B, N, ...),
            ``K0``, ``K1``, ``T_0to1``, ``x0_gt``, ``x1_gt``).
        seed: the torch seed of the forward.

    Returns:
        ``(grads, info)``: ``{parameter name: gradient}`` (zeros where a parameter gets
        none) and ``{"loss", "solver_iters" (mean IHLS steps per solve), "frac_converged"}``.
    """
    torch.manual_seed(seed)
    module.zero_grad(set_to_none=True)
    out = module(batch)
    total, _ = module.loss(out["F"], batch, valid=out["converged"], weights=out["weights"])
    total.backward()
    grads = {name: (p.grad.detach().clone() if p.grad is not None else torch.zeros_like(p))
             for name, p in module.named_parameters() if p.requires_grad}
    iters = out["iterations"]
    info = {"loss": float(total.detach()),
            "solver_iters": float(iters.double().mean()) if iters.numel() else 0.0,
            "frac_converged": float(out["converged"].double().mean())}
    return grads, info


def _flat(grads: Mapping[str, Tensor], names: Sequence[str]) -> Tensor:
    return torch.cat([grads[n].detach().double().flatten() for n in names]) if names \
        else torch.zeros(0, dtype=torch.float64)


def gradient_agreement(reference: Mapping[str, Tensor], other: Mapping[str, Tensor],
                       groups: Sequence[str] = ()) -> dict[str, float]:
    """How the gradient ``other`` agrees with ``reference`` (both keyed by parameter name).

    Args:
        reference, other: ``{name: tensor}`` with the same names and shapes.
        groups: name prefixes (e.g. ``"head.g_init"``) that also get a cosine of their own.

    Returns:
        ``cosine`` (of the flattened gradients), ``rel_error`` (||g - g_ref|| / ||g_ref||),
        ``norm_ratio`` (||g|| / ||g_ref||) and ``cosine/<group>`` per group; nan where a
        norm is zero.

    Raises:
        ValueError: when the names or shapes differ.
    """
    if set(reference) != set(other):
        raise ValueError(f"gradient_agreement: parameter names differ: "
                         f"{sorted(set(reference) ^ set(other))}")
    names = sorted(reference)
    for n in names:
        if reference[n].shape != other[n].shape:
            raise ValueError(f"gradient_agreement: {n}: shapes {tuple(reference[n].shape)} "
                             f"and {tuple(other[n].shape)}")

    def cosine(a: Tensor, b: Tensor) -> float:
        denom = float(a.norm() * b.norm())
        return float(a @ b) / denom if denom > 0 else math.nan

    g_ref, g = _flat(reference, names), _flat(other, names)
    ref_norm = float(g_ref.norm())
    out = {"cosine": cosine(g, g_ref),
           "rel_error": float((g - g_ref).norm()) / ref_norm if ref_norm > 0 else math.nan,
           "norm_ratio": float(g.norm()) / ref_norm if ref_norm > 0 else math.nan}
    for prefix in groups:
        part = [n for n in names if n == prefix or n.startswith(prefix + ".")]
        out[f"cosine/{prefix}"] = cosine(_flat(other, part), _flat(reference, part))
    return out


def compare_backwards(modules: Mapping[str, nn.Module], batch: Mapping[str, Any],
                      reference: str, seed: int = 0,
                      groups: Sequence[str] = ("head.g_init", "head.g_ref")
                      ) -> list[dict[str, Any]]:
    """The gradient of each module on one batch against the ``reference`` module's.

    The modules should hold equal weights and differ in their backward only (e.g. the
    ``solver.backward`` points of conf/ablation), so that the rows tell a difference in
    gradients apart from a difference in what training does with them.

    Args:
        modules: ``{variant name: geometry-head module}``.
        batch: a collated training batch (see :func:`head_gradients`).
        reference: the name of the reference module.
        seed: the torch seed of every forward.
        groups: parameter-name prefixes that get a cosine of their own.

    Returns:
        One row per module, in order: ``variant``, :func:`gradient_agreement`'s keys
        (the reference against itself: cosine 1) and :func:`head_gradients`'s ``info``.

    Raises:
        UsageError: when ``reference`` is not one of ``modules``.
    """
    if reference not in modules:
        raise UsageError(f"compare_backwards: reference {reference!r} is not one of "
                         f"{sorted(modules)}")
    grads, infos = {}, {}
    for name, module in modules.items():
        grads[name], infos[name] = head_gradients(module, batch, seed)
    return [{"variant": name, **gradient_agreement(grads[reference], grads[name], groups),
             **infos[name]} for name in modules]
