"""GTSAM factors for odometry and aiding, with the axes each measurement really has.

Axis order everywhere in icenav: ``x, y, z, roll, pitch, yaw`` (body frame of the earlier pose for
relative motion; ZYX Euler angles, dissertation eq. 18-21).  GTSAM's Pose3 tangent is rotation first,
then translation; :func:`axes_noise` is the one place that carries a covariance from our axes to it.

A sonar measures x, y and yaw only.  Its factor is GTSAM's ``BetweenFactorPose3`` with a noise model
whose square-root information whitens exactly those three axes and has zero rows for z, roll and pitch
(:func:`partial_between`), so the graph never holds a made-up z, roll or pitch for it; full 6-DOF
camera motion uses the same construction on all six axes.  Odometry and the default aiding (depth,
level) are GTSAM's own factors; heading and altitude-change aiding are Python ``CustomFactor``s.
"""

from __future__ import annotations

import math
from typing import Sequence

import gtsam
import numpy as np

from ..core.geometry import euler_zyx_rows, matrix_to_euler_zyx, se2_log
from ..core.types import MOTION_AXES as AXES

_ANGLE = {3, 4, 5}
_SIX = [0, 1, 2, 3, 4, 5]


def axis_indices(axes: Sequence[str | int] | np.ndarray) -> list[int]:
    """Indices into ``AXES`` from names or indices, or from a boolean mask of length 6."""
    if isinstance(axes, np.ndarray) and axes.dtype == bool:
        return [i for i, m in enumerate(axes.tolist()) if m]
    return [AXES.index(a) if isinstance(a, str) else int(a) for a in axes]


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


_IDENTITY3 = [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]]


def _body_to_euler_rates(roll: float, pitch: float) -> list[list[float]]:
    """E^-1: ZYX Euler angle rates (roll, pitch, yaw) from the body angular velocity (singular at a pitch
    of +-90 deg, never a step's: there the rates are those of a pitch 1e-6 rad short of it)."""
    sr, cr, cp = math.sin(roll), math.cos(roll), math.cos(pitch)
    cp = math.copysign(max(abs(cp), 1e-6), cp)
    tp = math.sin(pitch) / cp
    return [[1.0, sr * tp, cr * tp], [0.0, cr, -sr], [0.0, sr / cp, cr / cp]]


def axes_noise(Tm: np.ndarray, axes, cov: np.ndarray) -> gtsam.noiseModel.Base:
    """The noise model of a ``BetweenFactorPose3`` measuring ``Tm`` on only ``axes`` with covariance ``cov``
    (on those axes, our order and conventions: translation in the frame of the earlier pose, ZYX angles).

    The factor's error is ``e = Log(Tm^-1 Ti^-1 Tj)`` (rotation, then translation).  To first order, the
    deviation ``a`` of the axes from their measured values is ``a = M e`` with ``M`` = (translation:
    ``Rm u``; angles: ``E^-1 omega``, E the ZYX Euler-rate matrix at the measured roll and pitch).  With
    ``L^T L = cov^-1`` the square-root information is ``L M[axes]``: it whitens exactly the measured
    axes and has zero rows for the others, so the factor carries no information on what was not
    measured (GTSAM's own factor, evaluated in C++: a Python factor costs ~26 us a call)."""
    R = np.asarray(Tm, float)[:3, :3]
    _, pitch, roll = matrix_to_euler_zyx(R)
    return _noise(R.tolist(), roll, pitch, axis_indices(axes), cov)


def _noise(r: list, roll: float, pitch: float, idx: list[int], cov) -> gtsam.noiseModel.Base:
    """:func:`axes_noise` from the measured rotation as nested lists and its roll and pitch.  It runs for
    every odometry factor: the covariance is checked by numpy in one pass, the few dozen numbers of the
    square-root information are worked out as Python floats (numpy's per-call overhead would dominate)."""
    n = len(idx)
    c = np.asarray(cov, float)
    ok = c.shape == (n, n) and bool(np.isfinite(c).all())
    d = c.diagonal().tolist() if ok else []
    if not ok or not all(v > 0 for v in d):
        raise ValueError(f"covariance of {n} axes must be finite with positive variances, got {c.tolist()}")
    e_inv = _body_to_euler_rates(roll, pitch) if roll or pitch else _IDENTITY3
    zero = [0.0, 0.0, 0.0]
    # row k of M: our axis k from the factor's tangent (omega, u): translation Rm u, angles E^-1 omega
    M = [zero + r[k] if k < 3 else e_inv[k - 3] + zero for k in idx]
    if np.count_nonzero(c) == n:  # diagonal (its n variances are the only nonzeros)
        sd = [math.sqrt(v) for v in d]
        rows = [[v / sd[i] for v in M[i]] for i in range(n)]
    else:
        rows = (np.linalg.cholesky(np.linalg.inv(c)).T @ np.array(M)).tolist()
    return gtsam.noiseModel.Gaussian.SqrtInformation(np.array(rows + [[0.0] * 6] * (6 - n)), False)


def partial_between(key_i: int, key_j: int, axes, measured: Sequence[float], cov: np.ndarray,
                    kernel: str | None = None, k: float = 1.345) -> gtsam.BetweenFactorPose3:
    """A relative-motion factor with information on only ``axes`` of Ti^-1 Tj (translation components
    in the frame of i, ZYX angles of the relative rotation); ``measured`` and ``cov`` follow ``axes``,
    the axes not measured are taken as zero in the measured pose and carry no information
    (:func:`axes_noise`)."""
    idx = axis_indices(axes)
    meas = [float(v) for v in np.ravel(measured)]
    if len(meas) != len(idx):
        raise ValueError(f"partial_between: {len(idx)} axes, {len(meas)} values")
    full = [0.0] * 6
    for a, v in zip(idx, meas):
        full[a] = v
    r = euler_zyx_rows(full[5], full[4], full[3])
    pose = gtsam.Pose3(gtsam.Rot3(np.array(r)), np.array(full[:3]))
    return gtsam.BetweenFactorPose3(key_i, key_j, pose, robust(_noise(r, full[3], full[4], idx, cov), kernel, k))


def level_prior(key: int, sigma: float) -> gtsam.AttitudeFactorPose3:
    """Roll and pitch near zero: the body's z axis along the world's (both down), an error of two
    components (the tilt on the unit sphere, radians: roll and pitch to first order) with ``sigma``."""
    model = _LEVEL_NOISE.get(sigma)
    if model is None:
        model = _LEVEL_NOISE[sigma] = gtsam.noiseModel.Isotropic.Sigma(2, sigma)
    return gtsam.AttitudeFactorPose3(key, _DOWN, model, _DOWN)


_DOWN = gtsam.Unit3(np.array([0.0, 0.0, 1.0]))
_LEVEL_NOISE: dict[float, gtsam.noiseModel.Base] = {}  # per sigma: one (immutable) model serves every node


def depth_prior(key: int, z: float, sigma: float) -> gtsam.PoseTranslationPrior3D:
    """World z of the pose (down, m) with ``sigma``; no information on x and y."""
    return gtsam.PoseTranslationPrior3D(key, np.array([0.0, 0.0, z]),
                                        gtsam.noiseModel.Diagonal.Precisions(np.array([0.0, 0.0, sigma ** -2])))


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
    return gtsam.BetweenFactorPose3(key_i, key_j, pose3(T), robust(axes_noise(T, _SIX, cov6), kernel, k))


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


def _se2_log_jacobian(x: float, y: float, yaw: float) -> np.ndarray:
    """d se2_log(x, y, yaw) / d(x, y, yaw) (3 x 3): se2_log = (a x + h y, a y - h x, yaw), h = yaw / 2,
    a = h cot h."""
    h = 0.5 * yaw
    if abs(h) > 1e-4:
        a = h / math.tan(h)
        da = 1.0 / math.tan(h) - h / math.sin(h) ** 2  # d a / d h
    else:
        a, da = 1.0 - h * h / 3.0, -2.0 * h / 3.0
    return np.array([[a, h, 0.5 * (da * x + y)], [-h, a, 0.5 * (da * y - x)], [0.0, 0.0, 1.0]])


_XY_YAW = [0, 1, 5]


def _step_twist(A: gtsam.Pose3, B: gtsam.Pose3, dt: float, want_jac: bool):
    """The body twist (vx, vy, yaw rate) of the step A -> B over ``dt``: the SE(2) logarithm of its x, y,
    yaw (translation in A's frame, ZYX yaw) over its duration, and its Jacobians w.r.t. A and B (3 x 6)."""
    p, Ja, Jb = _relative_axes(A, B, _XY_YAW, want_jac)
    w = se2_log(*p.tolist()) / dt
    if not want_jac:
        return w, None, None
    G = _se2_log_jacobian(*p.tolist()) / dt
    return w, G @ Ja, G @ Jb


def _check_durations(*dts: float) -> None:
    if not all(dt > 0 for dt in dts):
        raise ValueError(f"step durations must be > 0, got {', '.join(map(str, dts))}")


def twist_continuity(key_a: int, key_b: int, key_c: int, dt_ab: float, dt_bc: float,
                     model: gtsam.noiseModel.Base) -> gtsam.CustomFactor:
    """The body twist of step b -> c equals that of step a -> b, up to a random walk (``model``: its
    sigma over the two steps).  A constant twist is a circular arc at constant speed, so the factor is
    zero along an arc.  Where no sensor measured the horizontal motion, a chain of them carries the
    velocity across the gap from both of its ends (:func:`twist_prior`)."""
    _check_durations(dt_ab, dt_bc)

    def error(this, values, H):
        ka, kb, kc = this.keys()
        A, B, C = values.atPose3(ka), values.atPose3(kb), values.atPose3(kc)
        w1, Ja, Jb1 = _step_twist(A, B, dt_ab, H is not None)
        w2, Jb2, Jc = _step_twist(B, C, dt_bc, H is not None)
        if H is not None:
            H[0], H[1], H[2] = -Ja, Jb2 - Jb1, Jc
        return w2 - w1

    return gtsam.CustomFactor(model, [key_a, key_b, key_c], error)


def twist_prior(key_a: int, key_b: int, dt: float, twist: Sequence[float], model: gtsam.noiseModel.Base) -> gtsam.CustomFactor:
    """The body twist of step a -> b is ``twist`` (vx, vy, yaw rate), with ``model``: an edge of a gap,
    where the velocity measured just before (or after) it meets the chain of :func:`twist_continuity`."""
    _check_durations(dt)
    w0 = np.asarray(twist, float).copy()

    def error(this, values, H):
        ka, kb = this.keys()
        w, Ja, Jb = _step_twist(values.atPose3(ka), values.atPose3(kb), dt, H is not None)
        if H is not None:
            H[0], H[1] = Ja, Jb
        return w - w0

    return gtsam.CustomFactor(model, [key_a, key_b], error)
