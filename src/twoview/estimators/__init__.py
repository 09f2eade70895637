"""Relative-pose estimators: one slot, one result type (glue-factory's solver slot).

Registered names: ``ransac``, ``magsac``, ``magsac_px`` (OpenCV), ``lsq``, ``ihls``
(classic), and ``learned`` (the GeometryHead), ``dfe`` and ``gradransac``, which load a trained
checkpoint (``build("learned", ckpt=PATH)``; :func:`requires_checkpoint` tells them apart).
Also ``poselib`` (PoseLib) and ``superansac`` (SupeRANSAC, the optional ``superansac`` extra:
building it without pysuperansac raises a UsageError naming the install command).
"""

import twoview.estimators.baselines  # noqa: F401  (registers dfe, gradransac)
from twoview.estimators.base import (
    ESTIMATORS,
    Estimator,
    EstimatorFailure,
    EstimatorResult,
    available_estimators,
    build,
    register,
    requires_checkpoint,
)
from twoview.estimators.classic import IHLSEstimator, LSQEstimator
from twoview.estimators.learned import LearnedEstimator
from twoview.estimators.opencv import MagsacEstimator, MagsacPxEstimator, RansacEstimator
from twoview.estimators.poselib import PoseLibEstimator
from twoview.estimators.superansac import SupeRansacEstimator

__all__ = [
    "ESTIMATORS",
    "Estimator",
    "EstimatorFailure",
    "EstimatorResult",
    "IHLSEstimator",
    "LSQEstimator",
    "LearnedEstimator",
    "MagsacEstimator",
    "MagsacPxEstimator",
    "PoseLibEstimator",
    "RansacEstimator",
    "SupeRansacEstimator",
    "available_estimators",
    "build",
    "register",
    "requires_checkpoint",
]
