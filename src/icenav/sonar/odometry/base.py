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

    def parameters(self) -> dict:
        """Every parameter the estimator runs with (what a run records, to be reproduced or compared)."""


def _lever(g: SonarGeometry) -> np.ndarray:
    """The sonar's place in the body, as an SE(2) matrix (T_body_sonar in the level plane)."""
    return se2(float(g.position[0]), float(g.position[1]), 0.0)


def _body_params(g: SonarGeometry, tx: float, ty: float, theta: float) -> np.ndarray:
    """(x, y, yaw) of the body motion for a ground-plane map ``q = R(theta) p + t`` of ice points
    (level sonar frame at t0 -> at t1): the sonar moved by the inverse map, the lever arm carries
    it to the body.  :func:`ice_map` is the inverse."""
    S = se2_inverse(se2(tx, ty, theta))  # T_s0_s1
    B = _lever(g)
    return np.array(se2_params(B @ S @ se2_inverse(B)))


def ice_map(g: SonarGeometry, x: float, y: float, yaw: float) -> np.ndarray:
    """The ground-plane map (3x3 SE(2)) of ice points, level sonar frame at t0 -> at t1, for a body
    motion (x, y, yaw): the inverse of :func:`_body_params`."""
    B = _lever(g)
    return se2_inverse(se2_inverse(B) @ se2(x, y, yaw) @ B)


def body_motion(g: SonarGeometry, R: np.ndarray, t: np.ndarray, t0: float, t1: float, cov_map: np.ndarray,
                inliers: int, extra_reason: str = "") -> Motion:
    """Body Motion from a ground-plane rigid map ``q = R p + t`` and the 3x3 covariance of the map's
    (tx, ty, theta); the covariance is carried to the body's (x, y, yaw) through the Jacobian of the
    conversion (central differences), so the sway-yaw correlation of a narrow fan is kept."""
    theta = float(np.arctan2(R[1, 0], R[0, 0]))
    p0 = np.array([float(t[0]), float(t[1]), theta])
    x, y, dyaw = _body_params(g, *p0)
    J = np.empty((3, 3))
    for k, h in enumerate((1e-5, 1e-5, 1e-7)):
        d = np.zeros(3)
        d[k] = h
        J[:, k] = (_body_params(g, *(p0 + d)) - _body_params(g, *(p0 - d))) / (2 * h)
    J[2] = np.where(np.abs(J[2]) > 1e3, 0.0, J[2])  # yaw wrap guard
    c3 = J @ np.asarray(cov_map, float).reshape(3, 3) @ J.T
    cov = np.diag([0.0, 0.0, UNMEASURED_VARIANCE, UNMEASURED_VARIANCE, UNMEASURED_VARIANCE, 0.0])
    idx = [0, 1, 5]
    cov[np.ix_(idx, idx)] = 0.5 * (c3 + c3.T)
    return Motion(t0=t0, t1=t1, T=se3(rot_z(dyaw), [x, y, 0.0]), axes=SONAR_AXES.copy(), scale_known=True,
                  inliers=int(inliers), covariance=cov, valid=True, reason=extra_reason)


def rigid_fit_covariance(q0: np.ndarray, R: np.ndarray, w: np.ndarray, sigma2: float) -> np.ndarray:
    """3x3 covariance of (tx, ty, theta) of a weighted 2-D rigid fit with residual variance sigma2:
    ``sigma2 (sum w J^T J)^-1`` with ``J = [[1, 0, -(Rp)_y], [0, 1, (Rp)_x]]`` per point."""
    rp = q0 @ R.T
    H = np.zeros((3, 3))
    H[0, 0] = H[1, 1] = w.sum()
    H[0, 2] = H[2, 0] = -(w * rp[:, 1]).sum()
    H[1, 2] = H[2, 1] = (w * rp[:, 0]).sum()
    H[2, 2] = (w * (rp * rp).sum(1)).sum()
    # weights are relative; scale them so that sum(w) counts the points
    H *= len(w) / max(w.sum(), 1e-12)
    return sigma2 * np.linalg.inv(H + 1e-12 * np.eye(3))


def frames_at_most(stamps, max_rate: float | None, tolerance: float = 0.05) -> np.ndarray:
    """Indices of the frames (stamps in s, increasing) an odometry pairs when it takes frames at most
    ``max_rate`` Hz: the first frame, then each frame at least ``(1 - tolerance) / max_rate`` s after
    the last one taken (the tolerance keeps every frame of a stream at ``max_rate`` with timing jitter).
    None or 0: every frame.  A function of the whole stamp sequence only, so a chunk of a dive or a
    resumed run takes the same frames.

    Why: the estimators are tuned on 2 Hz pairs (0.25 m apart at 0.5 m/s), and consecutive frames of a
    10 Hz sonar are 5 cm apart, where speckle that has not yet decorrelated holds tracks back (real FLS
    speckle is frozen while nothing moves).  On the 40 m surge at 10 Hz (benchmarks/bench_run.py's dive),
    lk-rigid on pairs 1 / 2 / 3 / 5 frames apart: surge bias -5.6 / -0.2 / +1.0 / +1.1 mm per m, yaw random
    walk 25.0 / 17.7 / 17.3 / 16.2 mdeg per sqrt(m), yaw bias -4.1 / +1.4 / +3.1 / +2.7 mdeg per m."""
    t = np.asarray(stamps, float)
    if not max_rate or len(t) < 2:
        return np.arange(len(t))
    gap = (1.0 - tolerance) / float(max_rate)
    if np.min(np.diff(t)) >= gap:
        return np.arange(len(t))
    keep, last = [0], t[0]
    for k in range(1, len(t)):
        if t[k] - last >= gap:
            keep.append(k)
            last = t[k]
    return np.asarray(keep)


ESTIMATORS: dict[str, type] = {}


def register(name: str):
    def deco(cls):
        cls.name = name
        ESTIMATORS[name] = cls
        return cls

    return deco


def make_estimator(name: str, geometry: SonarGeometry, **kw) -> SonarOdometry:
    if name not in ESTIMATORS:
        raise ConfigError(f"sonar method {name!r}: expected one of {', '.join(sorted(ESTIMATORS))}")
    return ESTIMATORS[name](geometry, **kw)
