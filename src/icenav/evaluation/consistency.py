"""Whether an odometry stream's covariances tell the truth about its errors.

The fusion weighs each frame pair by the covariance its estimator claims, so a claim that is too
small (or too large) moves the fused trajectory toward (or away from) that sensor for no reason.  Per
measured axis of each valid pair: the error against the true motion between the pair's stamps (body
frame at ``t0``; translation in metres, roll / pitch / yaw as Euler ZYX differences in radians),
normalised by the standard deviation the pair claimed, ``z = error / sd``.  For a calibrated Gaussian
claim the rms of z is 1 and 95.4 % of |z| are below 2.

The fused trajectory's own claim is its nodes' marginal standard deviations (``fusion/nodes.csv``):
``node_consistency`` compares each node's x, y and yaw error (both started at the origin, the truth
re-referenced to its pose at the first node) with them.  Node errors are drift, correlated from node
to node, so its rms z says whether the claimed growth of the uncertainty matches the drift over the
mission, not a per-node test.

One pair's z is not the whole test: a camera's keyframe pairs are differences of fits against one
keyframe, so their errors cancel pairwise and their covariances are divided to add up to about one
fit's (``CameraOdometryParams.keyframe_cov_power``).  So the same is also reported over windows of
``window`` consecutive valid pairs: the errors summed, the claimed variances summed (cross-covariances
between pairs are not in the tables), which is the uncertainty that reaches a trajectory.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass

import numpy as np

from ..core.geometry import matrix_to_euler_zyx, se3_inverse, wrap_angle
from ..core.types import MOTION_AXES, Motion, Trajectory
from .metrics import truth_from_first

#: share of |z| below 2 for a standard normal (the calibrated value of ``within_2sd_pct``)
GAUSSIAN_WITHIN_2SD_PCT = 95.45


@dataclass
class AxisConsistency:
    axis: str
    pairs: int
    error_rms: float  # m or rad
    claimed_sd_rms: float  # sqrt of the mean claimed variance, m or rad
    rms_z: float
    within_2sd_pct: float
    windows: int  # windows of ``window`` pairs (0: fewer pairs than one window)
    window_rms_z: float | None
    window_within_2sd_pct: float | None

    def as_dict(self) -> dict:
        return asdict(self)


def true_motion(truth: Trajectory, t0: float, t1: float) -> np.ndarray | None:
    """The true body motion from ``t0`` to ``t1`` (4 x 4, in the body frame at ``t0``), or None where
    the truth does not cover both stamps."""
    P0, P1 = truth.at(t0), truth.at(t1)
    if P0 is None or P1 is None:
        return None
    return se3_inverse(P0) @ P1


def motion_error(m: Motion, truth: Trajectory) -> np.ndarray | None:
    """A motion's error against the truth over its stamps: (6,) x, y, z (m) and roll, pitch, yaw (rad,
    Euler ZYX differences), or None where the truth does not cover both stamps."""
    D = true_motion(truth, m.t0, m.t1)
    if D is None:
        return None
    e = np.empty(6)
    e[:3] = m.T[:3, 3] - D[:3, 3]
    ypr_est, ypr_true = matrix_to_euler_zyx(m.T[:3, :3]), matrix_to_euler_zyx(D[:3, :3])
    e[3:] = wrap_angle(np.asarray(ypr_est[::-1]) - np.asarray(ypr_true[::-1]))  # roll, pitch, yaw
    return e


def pair_errors(motions: list[Motion], truth: Trajectory) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(errors (n, 6), claimed variances (n, 6), measured (n, 6) bool) of the valid motions with a
    covariance and truth at both stamps, in time order; an axis counts as measured when the motion says
    so, its variance is finite and positive, and (translation) its scale is known."""
    err, var, used = [], [], []
    for m in sorted((m for m in motions if m.valid and m.covariance is not None), key=lambda m: m.t0):
        e = motion_error(m, truth)
        if e is None:
            continue
        v = np.diag(m.covariance).astype(float)
        ok = np.asarray(m.axes, bool) & np.isfinite(v) & (v > 0)
        if not m.scale_known:
            ok[:3] = False
        err.append(e)
        var.append(np.where(ok, v, np.nan))
        used.append(ok)
    if not err:
        return np.empty((0, 6)), np.empty((0, 6)), np.empty((0, 6), bool)
    return np.array(err), np.array(var), np.array(used)


def _z_stats(e: np.ndarray, v: np.ndarray) -> tuple[float, float]:
    z = e / np.sqrt(v)
    return float(np.sqrt(np.mean(z ** 2))), float(100.0 * np.mean(np.abs(z) < 2.0))


def covariance_consistency(motions: list[Motion], truth: Trajectory, window: int = 10) -> dict[str, AxisConsistency]:
    """Per measured axis (``MOTION_AXES`` names): how the pairs' errors compare with their claimed
    covariances, pair by pair and over windows of ``window`` consecutive pairs (see the module)."""
    if window < 1:
        raise ValueError(f"window {window}: expected at least 1 pair")
    err, var, used = pair_errors(motions, truth)
    out = {}
    for k, axis in enumerate(MOTION_AXES):
        sel = used[:, k] if len(used) else np.zeros(0, bool)
        n = int(sel.sum())
        if n == 0:
            continue
        e, v = err[sel, k], var[sel, k]
        rms_z, within = _z_stats(e, v)
        nw = n // window
        w_rms = w_within = None
        if nw:
            ew = e[:nw * window].reshape(nw, window).sum(axis=1)
            vw = v[:nw * window].reshape(nw, window).sum(axis=1)
            w_rms, w_within = _z_stats(ew, vw)
        out[axis] = AxisConsistency(axis, n, float(np.sqrt(np.mean(e ** 2))), float(np.sqrt(np.mean(v))),
                                    rms_z, within, nw, w_rms, w_within)
    return out


def node_consistency(stamps: np.ndarray, xy_yaw: np.ndarray, sd: np.ndarray, truth: Trajectory) -> dict[str, AxisConsistency]:
    """x, y and yaw of a fused trajectory's nodes (``stamps`` (n,), ``xy_yaw`` (n, 3) from the origin,
    yaw in rad) against the truth, over their marginal standard deviations ``sd`` (n, 3; x and y in
    the trajectory's frame, yaw in rad).  Nodes outside the truth, or without a positive finite sd on
    an axis, do not count on it.  No windows (``window_*`` None): node errors are already sums."""
    stamps, xy_yaw, sd = np.asarray(stamps, float), np.asarray(xy_yaw, float), np.asarray(sd, float)
    inside = (stamps >= truth.stamps[0]) & (stamps <= truth.stamps[-1])
    if inside.sum() < 2:
        return {}
    gt = truth_from_first(truth, stamps[inside])
    est = xy_yaw[inside].copy()
    est[:, 2] = np.unwrap(est[:, 2])
    err = est - est[0] - gt
    err[:, 2] = wrap_angle(err[:, 2])
    out = {}
    for k, axis in enumerate(("x", "y", "yaw")):
        s = sd[inside, k]
        ok = np.isfinite(s) & (s > 0) & np.isfinite(err[:, k])
        if not ok.any():
            continue
        e, v = err[ok, k], s[ok] ** 2
        rms_z, within = _z_stats(e, v)
        out[axis] = AxisConsistency(axis, int(ok.sum()), float(np.sqrt(np.mean(e ** 2))), float(np.sqrt(np.mean(v))),
                                    rms_z, within, 0, None, None)
    return out
