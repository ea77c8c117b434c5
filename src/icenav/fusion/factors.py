"""GTSAM factors for odometry and aiding, with the axes each measurement really has.

Axis order everywhere in icenav: ``x, y, z, roll, pitch, yaw`` (body frame of the earlier pose for
relative motion; ZYX Euler angles, dissertation eq. 18-21).  GTSAM's Pose3 tangent is rotation first,
then translation; :func:`to_gtsam_order` is the one place that reorders a covariance.

A sonar measures x, y and yaw only.  It is represented by :func:`partial_between`, whose error has just
those three components (translation of the relative pose and its ZYX yaw), so the graph never holds a
made-up z, roll or pitch for it.  Full 6-DOF camera motion uses GTSAM's own ``BetweenFactorPose3``.
"""

from __future__ import annotations

from typing import Sequence

import gtsam
import numpy as np

from ..core.types import MOTION_AXES as AXES
_GTSAM_ORDER = [3, 4, 5, 0, 1, 2]  # gtsam tangent (rx, ry, rz, tx, ty, tz) from ours (x, y, z, roll, pitch, yaw)
_ANGLE = {3, 4, 5}


def axis_indices(axes: Sequence[str] | np.ndarray) -> list[int]:
    """Indices into ``AXES`` from names, or from a boolean mask of length 6."""
    if isinstance(axes, np.ndarray) and axes.dtype == bool:
        return [int(i) for i in np.flatnonzero(axes)]
    return [AXES.index(a) for a in axes]


def to_gtsam_order(cov6: np.ndarray) -> np.ndarray:
    """Covariance in our axis order -> GTSAM Pose3 tangent order (rotation, then translation)."""
    p = _GTSAM_ORDER
    return np.asarray(cov6, float)[np.ix_(p, p)]


def pose3(T: np.ndarray) -> gtsam.Pose3:
    return gtsam.Pose3(np.asarray(T, float))


def robust(model: gtsam.noiseModel.Base, kernel: str | None, k: float) -> gtsam.noiseModel.Base:
    """Wrap a noise model in a Huber or Cauchy M-estimator (``kernel`` None: unchanged)."""
    if not kernel or kernel == "none":
        return model
    est = {"huber": gtsam.noiseModel.mEstimator.Huber, "cauchy": gtsam.noiseModel.mEstimator.Cauchy}[kernel].Create(k)
    return gtsam.noiseModel.Robust.Create(est, model)


def gaussian(cov: np.ndarray) -> gtsam.noiseModel.Base:
    """A noise model from a covariance, diagonal when it is.  Variances must be > 0 (a zero sigma would
    become a hard constraint in GTSAM)."""
    cov = np.asarray(cov, float)
    d = np.diag(cov)
    if not np.all(np.isfinite(cov)) or np.any(d <= 0):
        raise ValueError(f"covariance must be finite with positive variances, got diagonal {d}")
    if np.count_nonzero(cov - np.diag(d)) == 0:
        return gtsam.noiseModel.Diagonal.Variances(d)
    return gtsam.noiseModel.Gaussian.Covariance(cov)


def _angles_with_jacobians(R: gtsam.Rot3, which: list[int]):
    """ZYX roll, pitch, yaw of R and their 1x3 Jacobians w.r.t. R's right tangent.  At gimbal lock
    (pitch +-90 deg, reachable by a wild optimiser step) GTSAM has no derivative; a central
    difference stands in, so the step is rejected by the optimiser instead of aborting it."""
    vals, jacs = [], []
    for k in which:
        f = lambda Q, k=k: (Q.roll, Q.pitch, Q.yaw)[k - 3]()  # noqa: E731
        H = np.zeros((1, 3), order="F")
        try:
            vals.append((R.roll, R.pitch, R.yaw)[k - 3](H))
        except RuntimeError:
            vals.append(f(R))
            for c in range(3):
                d = np.zeros(3)
                d[c] = 1e-6
                H[0, c] = (f(R.retract(d)) - f(R.retract(-d))) / 2e-6
        jacs.append(H)
    return vals, jacs


def _relative_axes(Ti: gtsam.Pose3, Tj: gtsam.Pose3, idx: list[int], want_jac: bool):
    """Selected axes of Ti^-1 Tj and, when asked, their Jacobians w.r.t. Ti and Tj (len(idx) x 6 each)."""
    if not want_jac:
        rel = Ti.between(Tj)
        t = rel.translation()
        R = rel.rotation()
        ang = {3: R.roll(), 4: R.pitch(), 5: R.yaw()}
        return np.array([t[k] if k < 3 else ang[k] for k in idx]), None, None
    H1 = np.zeros((6, 6), order="F")
    H2 = np.zeros((6, 6), order="F")
    rel = Ti.between(Tj, H1, H2)
    rot = rel.rotation()
    t = rel.translation()
    D = np.zeros((len(idx), 6))
    vals = np.empty(len(idx))
    Rm = rot.matrix() if min(idx) < 3 else None
    rot_idx = [k for k in idx if k >= 3]
    ang_vals, ang_jacs = _angles_with_jacobians(rot, rot_idx) if rot_idx else ([], [])
    for n, k in enumerate(idx):
        if k < 3:
            vals[n] = t[k]
            D[n, 3:] = Rm[k]  # d t / d(omega, v) = [0, R]
        else:
            j = rot_idx.index(k)
            vals[n] = ang_vals[j]
            D[n, :3] = ang_jacs[j][0]
    return vals, D @ H1, D @ H2


def _residual(pred: np.ndarray, meas: np.ndarray, idx: list[int]) -> np.ndarray:
    e = pred - meas
    for n, k in enumerate(idx):
        if k in _ANGLE:
            e[n] = (e[n] + np.pi) % (2 * np.pi) - np.pi
    return e


def partial_between(key_i: int, key_j: int, axes, measured: Sequence[float], model: gtsam.noiseModel.Base) -> gtsam.CustomFactor:
    """A relative-motion factor on only ``axes`` of Ti^-1 Tj (translation components in the frame of i,
    ZYX angles of the relative rotation).  ``measured`` and the noise model follow ``axes``."""
    idx = axis_indices(axes)
    meas = np.asarray(measured, float).copy()
    if meas.shape != (len(idx),) or model.dim() != len(idx):
        raise ValueError(f"partial_between: {len(idx)} axes, {meas.shape} values, noise of dim {model.dim()}")

    def error(this, values, H):
        ki, kj = this.keys()
        Ti, Tj = values.atPose3(ki), values.atPose3(kj)
        pred, J1, J2 = _relative_axes(Ti, Tj, idx, H is not None)
        if H is not None:
            H[0] = J1
            H[1] = J2
        return _residual(pred, meas, idx)

    return gtsam.CustomFactor(model, [key_i, key_j], error)


def axis_prior(key: int, axes, measured: Sequence[float], model: gtsam.noiseModel.Base) -> gtsam.CustomFactor:
    """An absolute measurement of some axes of one pose in the world frame (depth: ``z``; heading: ``yaw``)."""
    idx = axis_indices(axes)
    meas = np.asarray(measured, float).copy()
    if meas.shape != (len(idx),) or model.dim() != len(idx):
        raise ValueError(f"axis_prior: {len(idx)} axes, {meas.shape} values, noise of dim {model.dim()}")
    ident = gtsam.Pose3()

    def error(this, values, H):
        T = values.atPose3(this.keys()[0])
        pred, _, J = _relative_axes(ident, T, idx, H is not None)
        if H is not None:
            H[0] = J
        return _residual(pred, meas, idx)

    return gtsam.CustomFactor(model, [key], error)


def between6(key_i: int, key_j: int, T: np.ndarray, cov6: np.ndarray, kernel: str | None = None, k: float = 1.345):
    """Full relative pose factor; ``cov6`` in our axis order."""
    return gtsam.BetweenFactorPose3(key_i, key_j, pose3(T), robust(gaussian(to_gtsam_order(cov6)), kernel, k))


def world_z_between(key_i: int, key_j: int, dz: float, model: gtsam.noiseModel.Base) -> gtsam.CustomFactor:
    """The change of world z (down) from pose i to pose j: ``z_j - z_i = dz``."""
    ident = gtsam.Pose3()

    def error(this, values, H):
        ki, kj = this.keys()
        zi, _, Ji = _relative_axes(ident, values.atPose3(ki), [2], H is not None)
        zj, _, Jj = _relative_axes(ident, values.atPose3(kj), [2], H is not None)
        if H is not None:
            H[0] = -Ji
            H[1] = Jj
        return np.array([zj[0] - zi[0] - dz])

    return gtsam.CustomFactor(model, [key_i, key_j], error)
