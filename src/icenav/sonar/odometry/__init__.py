"""Sonar odometry estimators (x, y, yaw from consecutive FLS frames), chosen by name."""

from .base import ESTIMATORS, SonarOdometry, make_estimator

__all__ = ["ESTIMATORS", "SonarOdometry", "make_estimator"]
