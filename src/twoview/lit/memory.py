"""Peak live-tensor memory on any device, including the CPU (where torch has no counter).

A TorchDispatchMode sees every tensor produced by an ATen op, forward and backward, and a
weakref finaliser sees it die; the running sum of live storage bytes gives the peak.
Storages shared by views are counted once. On CUDA, torch's own counter is used instead.
"""

from __future__ import annotations

import weakref
from collections.abc import Callable

import torch
from torch.utils._python_dispatch import TorchDispatchMode
from torch.utils._pytree import tree_flatten

__all__ = ["LiveTensorMemory", "peak_bytes"]


class LiveTensorMemory(TorchDispatchMode):
    """Tracks live and peak bytes of tensors created while the mode is active.

    Args:
        ignore: tensors created outside whose storages must not count (e.g. the inputs).

    Attributes:
        live: bytes of the storages created under the mode that are still alive.
        peak: the largest ``live`` seen.
    """

    def __init__(self, ignore: tuple[torch.Tensor, ...] = ()) -> None:
        super().__init__()
        self.live = 0
        self.peak = 0
        self._ignore = {t.untyped_storage().data_ptr() for t in ignore}
        # storage pointer -> [bytes, number of live tensors using it]
        self._storages: dict[int, list[int]] = {}

    def _release(self, ptr: int) -> None:
        entry = self._storages.get(ptr)
        if entry is None:
            return
        entry[1] -= 1
        if entry[1] == 0:
            self.live -= entry[0]
            del self._storages[ptr]

    def __torch_dispatch__(self, func, types, args=(), kwargs=None):
        out = func(*args, **(kwargs or {}))
        for t in tree_flatten(out)[0]:
            if not isinstance(t, torch.Tensor) or t.device.type == "meta":
                continue
            ptr = t.untyped_storage().data_ptr()
            if ptr == 0 or ptr in self._ignore:
                continue
            entry = self._storages.get(ptr)
            if entry is None:
                entry = self._storages[ptr] = [t.untyped_storage().nbytes(), 0]
                self.live += entry[0]
                self.peak = max(self.peak, self.live)
            entry[1] += 1
            weakref.finalize(t, self._release, ptr)
        return out


def peak_bytes(
    fn: Callable[[], object], device: torch.device, inputs: tuple[torch.Tensor, ...] = ()
) -> int:
    """Peak bytes of tensors allocated by ``fn()``; ``inputs`` (created outside) don't count.

    On CUDA: torch's peak counter above what was allocated before; elsewhere the peak of
    :class:`LiveTensorMemory` (every ATen op's outputs, forward and backward).
    """
    if device.type == "cuda":
        torch.cuda.synchronize(device)
        torch.cuda.reset_peak_memory_stats(device)
        base = torch.cuda.memory_allocated(device)
        fn()
        torch.cuda.synchronize(device)
        return torch.cuda.max_memory_allocated(device) - base
    tracker = LiveTensorMemory(ignore=inputs)
    with tracker:
        fn()
    return tracker.peak
