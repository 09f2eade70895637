"""Peak live-tensor memory on any device: :mod:`twoview.lit.memory`, re-exported for the
scripts here (``from memory import peak_bytes``)."""

from twoview.lit.memory import LiveTensorMemory, peak_bytes

__all__ = ["LiveTensorMemory", "peak_bytes"]
