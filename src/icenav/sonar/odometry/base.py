"""The interface every sonar odometry estimator follows, and the registry that picks one by name."""

from __future__ import annotations

from typing import Protocol

import numpy as np

from ...core.errors import ConfigError
from ...core.geometry import rot_z, se2, se2_inverse, se2_params, se3
from ...core.types import SONAR_AXES, Motion
from ..geometry import SonarGeometry

#: variance given to the axes a sonar does not measure (z, roll, pitch): large, never infinite or zero
UNMEASURED_VARIANCE = 1e6


class SonarOdometry(Protocol):
    name: str

    def estimate(self, img0: np.ndarray, img1: np.ndarray, t0: float, t1: float, altitude: float) -> Motion:
        """Motion of the body from t0 to t1 (in the body at t0) from two polar frames; ``altitude`` is the
        sonar's height below the ice (m).  A frame pair that cannot be trusted gives a rejected Motion."""


def body_motion(g: SonarGeometry, R: np.ndarray, t: np.ndarray, t0: float, t1: float, var_xyyaw, inliers: int,
                extra_reason: str = "") -> Motion:
    """Body motion from a ground-plane rigid map ``q = R p + t`` (ice points in the level sonar frame
    at t0 -> at t1).  The sonar moved by the inverse map; the lever arm carries it to the body."""
    yaw = float(np.arctan2(R[1, 0], R[0, 0]))
    S = se2_inverse(se2(float(t[0]), float(t[1]), yaw))  # T_s0_s1
    px, py = float(g.position[0]), float(g.position[1])
    B = se2(px, py, 0.0)
    x, y, dyaw = se2_params(B @ S @ se2_inverse(B))
    cov = np.diag([var_xyyaw[0], var_xyyaw[1], UNMEASURED_VARIANCE, UNMEASURED_VARIANCE, UNMEASURED_VARIANCE, var_xyyaw[2]])
    return Motion(t0=t0, t1=t1, T=se3(rot_z(dyaw), [x, y, 0.0]), axes=SONAR_AXES.copy(), scale_known=True,
                  inliers=int(inliers), covariance=cov, valid=True, reason=extra_reason)


ESTIMATORS: dict[str, type] = {}


def register(name: str):
    def deco(cls):
        cls.name = name
        ESTIMATORS[name] = cls
        return cls

    return deco


def make_estimator(name: str, geometry: SonarGeometry, **kw) -> SonarOdometry:
    from . import dense, lk_rigid, phase  # noqa: F401  (registers)

    if name not in ESTIMATORS:
        raise ConfigError(f"sonar method {name!r}: expected one of {', '.join(sorted(ESTIMATORS))}")
    return ESTIMATORS[name](geometry, **kw)
