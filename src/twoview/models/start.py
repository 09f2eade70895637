"""The start slot of the geometry head: F_0 (and, where a start finds one, a pose) from gamma_0.

One contract for every start, in training and at test time: ``start(frame, gamma0)`` with
the head's :class:`HeadFrame` and the g_init weights gamma_0 returns a :class:`StartFit`.
The starts, by the name that ``model/start=NAME`` and the learned estimator's ``start``
take (:func:`build_start`):

* ``eight_point``: the paper's gamma_0-weighted 8-point fit on all matches
  (:class:`EightPointStart`);
* ``guided``: a gamma_0-guided 8-point hypothesize-and-verify search
  (:class:`~twoview.models.guided_start.GuidedStart`);
* ``poselib``: PoseLib's calibrated 5-point LO-RANSAC in the PROSAC order of gamma_0
  (:class:`~twoview.models.poselib_start.PoseLibStart`), which also returns its pose.
"""

from __future__ import annotations

from typing import Any

from torch import Tensor, nn

from twoview.errors import UsageError
from twoview.geometry import weighted_eight_point
from twoview.models.frame import HeadFrame, StartFit
from twoview.models.guided_start import GuidedStart
from twoview.models.poselib_start import PoseLibStart

__all__ = ["STARTS", "EightPointStart", "build_start"]


class EightPointStart(nn.Module):
    """F_0 = the gamma_0-weighted 8-point fit on all valid matches (the paper's start)."""

    def forward(self, frame: HeadFrame, gamma0: Tensor) -> StartFit:
        """Args: frame, the head's batch; gamma0 (B, N) weights, 0 at padding."""
        return StartFit(weighted_eight_point(frame.c0, frame.c1, gamma0))


STARTS: dict[str, type[nn.Module]] = {
    "eight_point": EightPointStart, "guided": GuidedStart, "poselib": PoseLibStart,
}
"""Start name -> class; ``conf/model/start/<name>.yaml`` holds the same defaults."""


def build_start(name: str, **overrides: Any) -> nn.Module:
    """The start ``name`` (a key of :data:`STARTS`) with its constructor defaults.

    Raises:
        ValueError: an unknown name (the message lists the valid ones).
    """
    if name not in STARTS:
        raise UsageError(f"unknown start {name!r}; valid: {', '.join(sorted(STARTS))}")
    return STARTS[name](**overrides)
