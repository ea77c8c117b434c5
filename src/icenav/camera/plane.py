"""Camera motion over a known plane: ``x1 ~ (R + t n^T / d) x0`` with the ice plane's normal ``n`` and
distance ``d`` known in the first camera frame (from the altitude and the camera mounting).

Decomposing a homography (Malis and Vargas 2007, OpenCV's ``decomposeHomographyMat``) re-estimates the
normal from the image; with little translation (turning on the spot, hovering) that normal is noise
and the decomposition picks the wrong branch.  Here the normal is known up to the vehicle's roll and
pitch and the ice's slope: rotation, metric translation and a small tilt of the normal (8 values, the
tilt held to the level normal by a prior of ``tilt_sigma``) are fitted to the tracked points by
Levenberg-Marquardt on the transfer error, started from every decomposition branch and from the pure
rotation, and the best fit is kept.  Its covariance follows from the Jacobian and the residual spread.
numpy only.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


def _hat(w):
    return np.array([[0, -w[2], w[1]], [w[2], 0, -w[0]], [-w[1], w[0], 0]])


def exp_so3(w: np.ndarray) -> np.ndarray:
    th = float(np.linalg.norm(w))
    K = _hat(w)
    if th < 1e-9:
        return np.eye(3) + K
    return np.eye(3) + np.sin(th) / th * K + (1 - np.cos(th)) / th ** 2 * K @ K


def log_so3(R: np.ndarray) -> np.ndarray:
    """Rotation vector of a rotation matrix."""
    c = float(np.clip((np.trace(R) - 1) / 2, -1.0, 1.0))
    th = np.arccos(c)
    v = np.array([R[2, 1] - R[1, 2], R[0, 2] - R[2, 0], R[1, 0] - R[0, 1]])
    return 0.5 * v if th < 1e-6 else th / (2 * np.sin(th)) * v


def right_jacobian_inv(phi: np.ndarray) -> np.ndarray:
    """d log(exp(phi) exp(d)) / d d at d = 0 (the inverse right Jacobian of SO(3))."""
    th = float(np.linalg.norm(phi))
    K = _hat(phi)
    if th < 1e-6:
        return np.eye(3) + 0.5 * K + K @ K / 12.0
    return np.eye(3) + 0.5 * K + (1.0 / th ** 2 - (1 + np.cos(th)) / (2 * th * np.sin(th))) * K @ K


def nearest_rotation(M: np.ndarray) -> np.ndarray:
    U, _, Vt = np.linalg.svd(M)
    D = np.diag([1.0, 1.0, np.sign(np.linalg.det(U @ Vt))])
    return U @ D @ Vt


@dataclass
class PlaneFit:
    R: np.ndarray  # camera points map X1 = R X0 + t
    t: np.ndarray  # metres
    rms: float  # transfer residual, normalised image units
    cov: np.ndarray  # 6x6 of (rotation vector, translation) perturbations, right-multiplied on R
    iterations: int
    normal: np.ndarray  # the fitted plane normal (camera 0)


def _basis(n):
    a = np.array([1.0, 0.0, 0.0]) if abs(n[0]) < 0.9 else np.array([0.0, 1.0, 0.0])
    e1 = np.cross(n, a)
    e1 /= np.linalg.norm(e1)
    return e1, np.cross(n, e1)


class _Model:
    """Transfer residuals of (R, t, tilt) plus the tilt prior, all in normalised image units."""

    def __init__(self, X0, x1, n, d, tilt_sigma, prior_unit, level_axes=None, level_sigma=None):
        self.X0, self.x1, self.n, self.d = X0, x1, n, d
        self.e1, self.e2 = _basis(n)
        self.w = prior_unit / tilt_sigma
        # optional prior on the rotation about the vehicle's roll and pitch axes (camera frame)
        self.level_axes = None if level_axes is None or not level_sigma else np.asarray(level_axes, float)
        self.wl = prior_unit / level_sigma if self.level_axes is not None else 0.0

    def normal(self, tilt):
        m = self.n + tilt[0] * self.e1 + tilt[1] * self.e2
        return m / np.linalg.norm(m)

    def jacobian(self, R, t, tilt):
        """d residual / d (rotation vector right-multiplied on R, t, tilt), analytic."""
        m = self.normal(tilt)
        v = self.n + tilt[0] * self.e1 + tilt[1] * self.e2
        dm = (np.eye(3) - np.outer(m, m)) @ np.column_stack([self.e1, self.e2]) / np.linalg.norm(v)  # 3 x 2
        X0, d = self.X0, self.d
        p = X0 @ (R + np.outer(t, m) / d).T
        iz = 1.0 / p[:, 2]
        u = p[:, :2] * iz[:, None]
        # du/dp = [I | -u] / z; rows of du/dp @ R
        AR = (R[None, :2, :] - u[:, :, None] * R[None, 2:3, :]) * iz[:, None, None]  # N x 2 x 3
        # dp/dtheta = -R [X0]x, so a row a of du/dp @ R gives -a [X0]x = X0 x a
        X = X0[:, None, :]
        Jth = np.stack([X[..., 1] * AR[..., 2] - X[..., 2] * AR[..., 1],
                        X[..., 2] * AR[..., 0] - X[..., 0] * AR[..., 2],
                        X[..., 0] * AR[..., 1] - X[..., 1] * AR[..., 0]], axis=-1)
        s = X0 @ m / d
        Jt = np.empty((len(X0), 2, 3))
        Jt[:, :, :2] = 0.0
        Jt[:, 0, 0] = Jt[:, 1, 1] = s * iz
        Jt[:, :, 2] = -u * (s * iz)[:, None]
        # dp/dtilt = t (X0 . dm) / d, and du/dp t = (t_xy - u t_z) / z
        At = (t[None, :2] - u * t[2]) * iz[:, None]  # N x 2
        Jtilt = At[:, :, None] * (X0 @ dm / d)[:, None, :]
        J = np.concatenate([Jth, Jt, Jtilt], axis=2).reshape(-1, 8)
        rows = [J, np.hstack([np.zeros((2, 6)), self.w * np.eye(2)])]
        if self.level_axes is not None:
            rows.append(np.hstack([self.wl * self.level_axes @ right_jacobian_inv(log_so3(R)), np.zeros((len(self.level_axes), 5))]))
        return np.vstack(rows)

    def residual(self, R, t, tilt):
        H = R + np.outer(t, self.normal(tilt)) / self.d
        p = self.X0 @ H.T
        r = (p[:, :2] / p[:, 2:3] - self.x1).ravel()
        out = [r, self.w * np.asarray(tilt)]
        if self.level_axes is not None:
            out.append(self.wl * (self.level_axes @ log_so3(R)))
        return np.concatenate(out)


def _refine(R, t, model: _Model, iterations=20):
    tilt = np.zeros(2)
    r = model.residual(R, t, tilt)
    cost = r @ r
    lam = 1e-6
    it = 0
    J = None
    for it in range(1, iterations + 1):
        J = model.jacobian(R, t, tilt)
        A = J.T @ J
        g = J.T @ r
        while True:
            try:
                step = -np.linalg.solve(A + lam * np.diag(np.diag(A) + 1e-12), g)
            except np.linalg.LinAlgError:
                return R, t, tilt, cost, J, it
            R2, t2, tilt2 = R @ exp_so3(step[:3]), t + step[3:6], tilt + step[6:]
            r2 = model.residual(R2, t2, tilt2)
            c2 = r2 @ r2
            if c2 <= cost:
                break
            lam *= 10
            if lam > 1e6:
                return R, t, tilt, cost, J, it
        done = cost - c2 < 1e-12 * max(cost, 1e-30) or np.abs(step).max() < 1e-10
        R, t, tilt, r, cost = R2, t2, tilt2, r2, c2
        lam = max(lam / 10, 1e-9)
        if done:
            break
    return R, t, tilt, cost, J, it


def fit_plane_motion(x0: np.ndarray, x1: np.ndarray, n: np.ndarray, d: float, starts: list[tuple[np.ndarray, np.ndarray]],
                     tilt_sigma: float = np.radians(5.0), pixel: float = 1e-3, level_axes: np.ndarray | None = None,
                     level_sigma: float | None = None, pure_rotation: bool = True) -> PlaneFit:
    """Fit (R, t) to normalised points ``x0 -> x1`` (N x 2) over the plane ``n . X = d`` of camera 0,
    whose normal may tilt by about ``tilt_sigma`` (rad); ``pixel``: one pixel in normalised units
    (1 / focal length), the scale of the priors.  ``starts``: initial (R, t) guesses; the pure
    rotation is tried too unless ``pure_rotation`` is False.  ``level_axes`` (2 x 3, camera frame) and ``level_sigma`` (rad): a
    prior holding the rotation about those axes (the vehicle's roll and pitch) near zero, which
    separates a small pitch from a small surge (they move the image alike)."""
    X0 = np.column_stack([x0, np.ones(len(x0))])
    n = np.asarray(n, float) / np.linalg.norm(n)
    model = _Model(X0, x1, n, d, tilt_sigma, pixel, level_axes, level_sigma)
    best = None
    tried = list(starts) + ([(starts[0][0] if starts else np.eye(3), np.zeros(3))] if pure_rotation or not starts else [])
    for R0, t0 in tried:
        out = _refine(nearest_rotation(R0), np.asarray(t0, float).ravel(), model)
        if best is None or out[3] < best[3]:
            best = out
    R, t, tilt, cost, J, it = best
    m = len(x0)
    r = model.residual(R, t, tilt)[: 2 * m]
    dof = max(1, 2 * m - 8)
    s2 = (r @ r) / dof
    try:
        cov = s2 * np.linalg.inv(J.T @ J)[:6, :6]
    except np.linalg.LinAlgError:
        cov = np.full((6, 6), np.inf)
    return PlaneFit(R, t, float(np.sqrt((r @ r) / max(1, m))), cov, it, model.normal(tilt))
