"""Sonar odometry estimators (x, y, yaw from consecutive FLS frames), chosen by name."""

from . import dense, lk_rigid, phase  # noqa: F401  (each registers its estimators)
from .base import ESTIMATORS, SonarOdometry, make_estimator

__all__ = ["ESTIMATORS", "SonarOdometry", "make_estimator"]
