"""Camera motion over a known plane: ``x1 ~ (R + t n^T / d) x0`` with the ice plane's normal ``n`` and
distance ``d`` known in the first camera frame (from the altitude and the camera mounting).

Decomposing a homography (Malis and Vargas 2007, OpenCV's ``decomposeHomographyMat``) re-estimates the
normal from the image; with little translation (turning on the spot, hovering) that normal is noise
and the decomposition picks the wrong branch.  Here the normal is known up to the vehicle's roll and
pitch and the ice's slope: rotation, metric translation and a small tilt of the normal (8 values, the
tilt held to the level normal by a prior of ``tilt_sigma``) are fitted to the tracked points by
Levenberg-Marquardt on the transfer error, started from every decomposition branch and from the pure
rotation, and the best fit is kept.  Its covariance follows from the Jacobian and the residual spread.
The whole Levenberg-Marquardt loop is compiled (numba, releasing the GIL so the run's other streams
go on meanwhile): in numpy the per-point sums cost ~8 ms a frame, most of it call overhead on N x 2 x 8
arrays, and the loop around compiled sums still held the GIL for ~3 s of the bench dive.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numba import njit


@njit(cache=True, nogil=True)
def hat(w):
    K = np.zeros((3, 3))
    K[0, 1], K[0, 2], K[1, 2] = -w[2], w[1], -w[0]
    K[1, 0], K[2, 0], K[2, 1] = w[2], -w[1], w[0]
    return K


@njit(cache=True, nogil=True)
def exp_so3(w: np.ndarray) -> np.ndarray:
    th = np.sqrt(w[0] * w[0] + w[1] * w[1] + w[2] * w[2])
    K = hat(w)
    if th < 1e-9:
        return np.eye(3) + K
    return np.eye(3) + np.sin(th) / th * K + (1 - np.cos(th)) / th ** 2 * (K @ K)


@njit(cache=True, nogil=True)
def log_so3(R: np.ndarray) -> np.ndarray:
    """Rotation vector of a rotation matrix."""
    c = min(max((R[0, 0] + R[1, 1] + R[2, 2] - 1) / 2, -1.0), 1.0)
    th = np.arccos(c)
    v = np.array([R[2, 1] - R[1, 2], R[0, 2] - R[2, 0], R[1, 0] - R[0, 1]])
    return 0.5 * v if th < 1e-6 else th / (2 * np.sin(th)) * v


@njit(cache=True, nogil=True)
def right_jacobian_inv(phi: np.ndarray) -> np.ndarray:
    """d log(exp(phi) exp(d)) / d d at d = 0 (the inverse right Jacobian of SO(3))."""
    th = np.sqrt(phi[0] * phi[0] + phi[1] * phi[1] + phi[2] * phi[2])
    K = hat(phi)
    if th < 1e-6:
        return np.eye(3) + 0.5 * K + (K @ K) / 12.0
    return np.eye(3) + 0.5 * K + (1.0 / th ** 2 - (1 + np.cos(th)) / (2 * th * np.sin(th))) * (K @ K)


def rotation_between(x0: np.ndarray, x1: np.ndarray) -> np.ndarray:
    """The rotation R taking the rays of normalised points ``x0`` to those of ``x1`` (N x 2) best in
    least squares over the unit rays (Kabsch): a camera that only turned, ``x1 ~ R x0``."""
    b0 = np.column_stack([x0, np.ones(len(x0))])
    b1 = np.column_stack([x1, np.ones(len(x1))])
    b0 /= np.linalg.norm(b0, axis=1, keepdims=True)
    b1 /= np.linalg.norm(b1, axis=1, keepdims=True)
    return nearest_rotation(b1.T @ b0)


def turn_camera_motion(R_body: np.ndarray, T_body_camera: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The camera's motion (R, t) as the plane fit gives it (``X1 = R X0 + t``, ``H = R + t n^T / d``)
    when the body only turns by ``R_body`` about its own origin: the camera, away from that origin,
    also moves."""
    R_bc, p_bc = T_body_camera[:3, :3], T_body_camera[:3, 3]
    R = R_bc.T @ R_body.T @ R_bc
    return R, -R @ (R_bc.T @ (R_body @ p_bc - p_bc))  # camera 1's position in camera 0, mapped


def turn_homography(R_body: np.ndarray, T_body_camera: np.ndarray, n: np.ndarray, d: float) -> np.ndarray:
    """``x1 ~ H x0`` over the plane ``n . X = d`` (camera 0) when the body only turns by ``R_body``
    about its own origin."""
    R, t = turn_camera_motion(R_body, T_body_camera)
    return R + np.outer(t, n) / d


def fit_turn(x0: np.ndarray, x1: np.ndarray, n: np.ndarray, d: float, T_body_camera: np.ndarray,
             iterations: int = 8) -> tuple[np.ndarray, float, np.ndarray]:
    """The body rotation (about the body origin, no translation) that best maps normalised points
    ``x0 -> x1`` (N x 2) over the plane ``n . X = d``: Gauss-Newton on the transfer error from the
    rays' rotation (Kabsch).  Returns (R_body, rms transfer error in normalised units, 3 x 3
    covariance of the body's rotation vector, right-multiplied, from the Jacobian and the residuals)."""
    R_bc = T_body_camera[:3, :3]
    R = R_bc @ rotation_between(x0, x1).T @ R_bc.T
    X0 = np.column_stack([x0, np.ones(len(x0))])

    def resid(Rb):
        q = X0 @ turn_homography(Rb, T_body_camera, n, d).T
        return (q[:, :2] / q[:, 2:3] - x1).ravel()

    def jacobian(R, r):
        J = np.empty((len(r), 3))
        for k in range(3):
            dw = np.zeros(3)
            dw[k] = 1e-7
            J[:, k] = (resid(R @ exp_so3(dw)) - r) / 1e-7
        return J

    r = resid(R)
    for _ in range(iterations):
        step = np.linalg.lstsq(jacobian(R, r), -r, rcond=None)[0]
        R = nearest_rotation(R @ exp_so3(step))
        r = resid(R)
        if np.linalg.norm(step) < 1e-10:
            break
    J = jacobian(R, r)
    try:
        cov = (r @ r) / max(1, len(r) - 3) * np.linalg.inv(J.T @ J)
    except np.linalg.LinAlgError:
        cov = np.full((3, 3), np.inf)
    return R, float(np.sqrt((r @ r) / max(1, len(x0)))), cov


def nearest_rotation(M: np.ndarray) -> np.ndarray:
    U, _, Vt = np.linalg.svd(M)
    D = np.diag([1.0, 1.0, np.sign(np.linalg.det(U @ Vt))])
    return U @ D @ Vt


@dataclass
class PlaneFit:
    R: np.ndarray  # camera points map X1 = R X0 + t
    t: np.ndarray  # metres
    rms: float  # transfer residual (whitened when the fit was), normalised image units
    cov: np.ndarray  # 6x6 of (rotation vector, translation) perturbations, right-multiplied on R
    iterations: int
    normal: np.ndarray  # the fitted plane normal (camera 0)


def _basis(n):
    a = np.array([1.0, 0.0, 0.0]) if abs(n[0]) < 0.9 else np.array([0.0, 1.0, 0.0])
    e1 = np.cross(n, a)
    e1 /= np.linalg.norm(e1)
    return e1, np.cross(n, e1)


@njit(cache=True, nogil=True)
def _transfer(X0, x1, H):
    """Transfer residuals (2N,) of the homography ``H`` mapping X0 (N x 3) onto x1 (N x 2)."""
    n = X0.shape[0]
    r = np.empty(2 * n)
    for i in range(n):
        a, b, c = X0[i, 0], X0[i, 1], X0[i, 2]
        iz = 1.0 / (H[2, 0] * a + H[2, 1] * b + H[2, 2] * c)
        r[2 * i] = (H[0, 0] * a + H[0, 1] * b + H[0, 2] * c) * iz - x1[i, 0]
        r[2 * i + 1] = (H[1, 0] * a + H[1, 1] * b + H[1, 2] * c) * iz - x1[i, 1]
    return r


@njit(cache=True, nogil=True)
def _whitened_transfer(X0, x1, Wp, H):
    """``_transfer`` with each point's two residuals multiplied by its symmetric 2 x 2 whitening matrix
    (rows of ``Wp``: w00, w01, w11)."""
    r = _transfer(X0, x1, H)
    for i in range(X0.shape[0]):
        a, b = r[2 * i], r[2 * i + 1]
        r[2 * i] = Wp[i, 0] * a + Wp[i, 1] * b
        r[2 * i + 1] = Wp[i, 1] * a + Wp[i, 2] * b
    return r


@njit(cache=True, nogil=True)
def _normal_equations(X0, x1, Wp, R, t, m, dm, d):
    """J^T J (8 x 8) and J^T r (8,) of the whitened transfer residuals at (R, t, normal m), J their
    derivative with respect to (rotation vector right-multiplied on R, t, the normal's two tilts, whose
    derivative of m is ``dm``, 3 x 2), analytic: du/dp = [I | -u] / z, dp/dtheta = -R [X0]x,
    dp/dt = X0 . m / d, dp/dtilt = t (X0 . dm) / d; each point's two rows and residuals multiplied by
    its whitening matrix (``Wp``)."""
    A = np.zeros((8, 8))
    g = np.zeros(8)
    J = np.empty((2, 8))
    rr = np.empty(2)
    H = R + np.outer(t, m) / d
    for i in range(X0.shape[0]):
        X = X0[i]
        p0 = H[0, 0] * X[0] + H[0, 1] * X[1] + H[0, 2] * X[2]
        p1 = H[1, 0] * X[0] + H[1, 1] * X[1] + H[1, 2] * X[2]
        iz = 1.0 / (H[2, 0] * X[0] + H[2, 1] * X[1] + H[2, 2] * X[2])
        s = (X[0] * m[0] + X[1] * m[1] + X[2] * m[2]) / d
        q0 = (X[0] * dm[0, 0] + X[1] * dm[1, 0] + X[2] * dm[2, 0]) / d
        q1 = (X[0] * dm[0, 1] + X[1] * dm[1, 1] + X[2] * dm[2, 1]) / d
        for k in range(2):
            u = (p0 if k == 0 else p1) * iz
            a0 = (R[k, 0] - u * R[2, 0]) * iz
            a1 = (R[k, 1] - u * R[2, 1]) * iz
            a2 = (R[k, 2] - u * R[2, 2]) * iz
            J[k, 0] = X[1] * a2 - X[2] * a1
            J[k, 1] = X[2] * a0 - X[0] * a2
            J[k, 2] = X[0] * a1 - X[1] * a0
            J[k, 3] = s * iz if k == 0 else 0.0
            J[k, 4] = s * iz if k == 1 else 0.0
            J[k, 5] = -u * s * iz
            at = (t[k] - u * t[2]) * iz
            J[k, 6] = at * q0
            J[k, 7] = at * q1
            rr[k] = u - x1[i, k]
        w00, w01, w11 = Wp[i, 0], Wp[i, 1], Wp[i, 2]
        for a in range(8):  # the point's two rows and residuals, whitened
            j0, j1 = J[0, a], J[1, a]
            J[0, a], J[1, a] = w00 * j0 + w01 * j1, w01 * j0 + w11 * j1
        r0, r1 = rr[0], rr[1]
        rr[0], rr[1] = w00 * r0 + w01 * r1, w01 * r0 + w11 * r1
        for k in range(2):
            r = rr[k]
            for a in range(8):
                g[a] += J[k, a] * r
                for b in range(a, 8):
                    A[a, b] += J[k, a] * J[k, b]
    for a in range(8):
        for b in range(a):
            A[a, b] = A[b, a]
    return A, g


@njit(cache=True, nogil=True)
def _unit_normal(n, e1, e2, tilt):
    """The normal tilted by ``tilt`` (2,) along e1, e2, and its derivative with respect to the tilts (3 x 2)."""
    v = n + tilt[0] * e1 + tilt[1] * e2
    nv = np.sqrt(v[0] * v[0] + v[1] * v[1] + v[2] * v[2])
    m = v / nv
    E = np.empty((3, 2))
    E[:, 0], E[:, 1] = e1, e2
    dm = (np.eye(3) - np.outer(m, m)) @ E / nv
    return m, dm


@njit(cache=True, nogil=True)
def _residual(X0, x1, Wp, n, e1, e2, d, w, L, wl, S, ws, Rbc, pbc, R, t, tilt):
    """Whitened transfer residuals (2N), the tilt prior (2), the level prior (rows of ``L``) and the body
    translation prior (rows of ``S``)."""
    m, _ = _unit_normal(n, e1, e2, tilt)
    rt = _whitened_transfer(X0, x1, Wp, R + np.outer(t, m) / d)
    k = 2 * X0.shape[0]
    r = np.empty(k + 2 + L.shape[0] + S.shape[0])
    r[:k] = rt
    r[k], r[k + 1] = w * tilt[0], w * tilt[1]
    if L.shape[0]:
        r[k + 2:k + 2 + L.shape[0]] = wl * (L @ log_so3(R))
    if S.shape[0]:
        r[k + 2 + L.shape[0]:] = ws * (S @ _body_translation(Rbc, pbc, R, t))
    return r


@njit(cache=True, nogil=True)
def _body_translation(Rbc, pbc, R, t):
    """The body's translation T_b0_b1 of a camera point map ``X1 = R X0 + t`` (camera ``T_body_camera``
    = (Rbc, pbc)): ``pbc - Rbc R^T Rbc^T pbc - Rbc R^T t``."""
    Rt = R.T
    return pbc - Rbc @ (Rt @ (Rbc.T @ pbc)) - Rbc @ (Rt @ t)


@njit(cache=True, nogil=True)
def _equations(X0, x1, Wp, n, e1, e2, d, w, L, wl, S, ws, Rbc, pbc, R, t, tilt):
    """J^T J and J^T r of all residuals (transfer and priors) at (R, t, tilt); J is the derivative with
    respect to (rotation vector right-multiplied on R, t, tilt)."""
    m, dm = _unit_normal(n, e1, e2, tilt)
    A, g = _normal_equations(X0, x1, Wp, R, t, m, dm, d)
    for k in range(2):
        A[6 + k, 6 + k] += w * w
        g[6 + k] += w * w * tilt[k]
    if L.shape[0]:
        phi = log_so3(R)
        J = (wl * L) @ right_jacobian_inv(phi)
        A[:3, :3] += J.T @ J
        g[:3] += J.T @ (wl * (L @ phi))
    if S.shape[0]:
        # d t_b / d(rotation right-multiplied) = -Rbc [q]x with q = R^T (Rbc^T pbc + t); d t_b / dt = -Rbc R^T
        q = R.T @ (Rbc.T @ pbc + t)
        Jb = np.zeros((3, 6))
        Jb[:, :3] = -Rbc @ hat(q)
        Jb[:, 3:] = -Rbc @ R.T
        Js = (ws * S) @ Jb
        rs = ws * (S @ _body_translation(Rbc, pbc, R, t))
        A[:6, :6] += Js.T @ Js
        g[:6] += Js.T @ rs
    return A, g


@njit(cache=True, nogil=True)
def _refine(X0, x1, Wp, n, e1, e2, d, w, L, wl, S, ws, Rbc, pbc, R, t, iterations):
    """Levenberg-Marquardt from (R, t) and no tilt; returns (R, t, tilt, cost, J^T J, iterations)."""
    tilt = np.zeros(2)
    r = _residual(X0, x1, Wp, n, e1, e2, d, w, L, wl, S, ws, Rbc, pbc, R, t, tilt)
    cost = np.sum(r * r)
    lam = 1e-6
    A = np.zeros((8, 8))
    it = 0
    for it in range(1, iterations + 1):
        A, g = _equations(X0, x1, Wp, n, e1, e2, d, w, L, wl, S, ws, Rbc, pbc, R, t, tilt)
        damp = np.diag(np.diag(A) + 1e-12)
        while True:
            try:
                step = -np.linalg.solve(A + lam * damp, g)
            except Exception:  # singular or not finite
                return R, t, tilt, cost, A, it
            R2, t2, tilt2 = R @ exp_so3(step[:3]), t + step[3:6], tilt + step[6:]
            r2 = _residual(X0, x1, Wp, n, e1, e2, d, w, L, wl, S, ws, Rbc, pbc, R2, t2, tilt2)
            c2 = np.sum(r2 * r2)
            if c2 <= cost:
                break
            lam *= 10
            if lam > 1e6:
                return R, t, tilt, cost, A, it
        done = cost - c2 < 1e-12 * max(cost, 1e-30) or np.abs(step).max() < 1e-10
        R, t, tilt, cost = R2, t2, tilt2, c2
        lam = max(lam / 10, 1e-9)
        if done:
            break
    return R, t, tilt, cost, A, it


class _Model:
    """Transfer residuals of (R, t, tilt) plus the tilt prior and the optional level and body-translation
    priors, all in normalised image units."""

    def __init__(self, X0, x1, n, d, tilt_sigma, prior_unit, level_axes=None, level_sigma=None, body=None, whiten=None):
        self.X0, self.x1, self.n, self.d = np.ascontiguousarray(X0, float), np.ascontiguousarray(x1, float), n, d
        # each point's symmetric 2 x 2 whitening of its residual (w00, w01, w11); identity by default
        self.Wp = (np.tile(np.array([1.0, 0.0, 1.0]), (len(X0), 1)) if whiten is None
                   else np.ascontiguousarray(whiten, float).reshape(len(X0), 3))
        self.e1, self.e2 = _basis(n)
        self.w = prior_unit / tilt_sigma
        # optional prior on the rotation about the vehicle's roll and pitch axes (camera frame)
        level = level_axes is not None and bool(level_sigma)
        self.level_axes = np.ascontiguousarray(level_axes, float) if level else np.zeros((0, 3))
        self.wl = prior_unit / level_sigma if level else 0.0
        # optional prior on the body's translation along body axes (rows of S), sd sigma (m): (T_body_camera, S, sigma)
        if body is not None and body[2]:
            T_bc, S, sigma = body
            self.Rbc, self.pbc = np.ascontiguousarray(T_bc[:3, :3], float), np.ascontiguousarray(T_bc[:3, 3], float)
            self.S, self.ws = np.ascontiguousarray(S, float).reshape(-1, 3), prior_unit / sigma
        else:
            self.Rbc, self.pbc, self.S, self.ws = np.eye(3), np.zeros(3), np.zeros((0, 3)), 0.0

    @property
    def args(self):
        return (self.X0, self.x1, self.Wp, self.n, self.e1, self.e2, float(self.d), float(self.w), self.level_axes, float(self.wl),
                self.S, float(self.ws), self.Rbc, self.pbc)

    def normal(self, tilt):
        return _unit_normal(self.n, self.e1, self.e2, np.asarray(tilt, float))[0]

    def normal_equations(self, R, t, tilt):
        return _equations(*self.args, np.ascontiguousarray(R, float), np.asarray(t, float), np.asarray(tilt, float))

    def transfer(self, R, t, tilt, whitened: bool = False):
        """The transfer residuals (2N,) alone (``whitened``: each point's by its whitening matrix)."""
        H = R + np.outer(t, self.normal(tilt)) / self.d
        return _whitened_transfer(self.X0, self.x1, self.Wp, H) if whitened else _transfer(self.X0, self.x1, H)

    def residual(self, R, t, tilt):
        return _residual(*self.args, np.ascontiguousarray(R, float), np.asarray(t, float), np.asarray(tilt, float))

    def refine(self, R, t, iterations=20):
        return _refine(*self.args, np.ascontiguousarray(R, float), np.ascontiguousarray(t, float), iterations)


def fit_plane_motion(x0: np.ndarray, x1: np.ndarray, n: np.ndarray, d: float, starts: list[tuple[np.ndarray, np.ndarray]],
                     tilt_sigma: float = np.radians(5.0), pixel: float = 1e-3, level_axes: np.ndarray | None = None,
                     level_sigma: float | None = None, pure_rotation: bool = True,
                     body_prior: tuple[np.ndarray, np.ndarray, float] | None = None,
                     whiten: np.ndarray | None = None) -> PlaneFit:
    """Fit (R, t) to normalised points ``x0 -> x1`` (N x 2) over the plane ``n . X = d`` of camera 0,
    whose normal may tilt by about ``tilt_sigma`` (rad); ``pixel``: one pixel in normalised units
    (1 / focal length), the scale of the priors.  ``starts``: initial (R, t) guesses; the pure
    rotation is tried too unless ``pure_rotation`` is False.  ``level_axes`` (2 x 3, camera frame) and ``level_sigma`` (rad): a
    prior holding the rotation about those axes (the vehicle's roll and pitch) near zero, which
    separates a small pitch from a small surge (they move the image alike).  ``body_prior``
    (T_body_camera, k x 3 body axes, sigma in m): a prior holding the body's translation along those axes
    (sway, heave) near zero, which separates a yaw from a sway on grazing ice (a forward camera).
    ``whiten`` (N x 3: w00, w01, w11): each point's symmetric 2 x 2 whitening of its transfer residual
    (``track_whitening``; its information about 1 on average, so the priors keep their weight); ``rms``
    and the covariance then follow from the whitened residuals (a track slid along its stripe is off
    where it says it cannot tell)."""
    X0 = np.column_stack([x0, np.ones(len(x0))])
    n = np.asarray(n, float) / np.linalg.norm(n)
    model = _Model(X0, x1, n, d, tilt_sigma, pixel, level_axes, level_sigma, body_prior, whiten)
    best = None
    tried = list(starts) + ([(starts[0][0] if starts else np.eye(3), np.zeros(3))] if pure_rotation or not starts else [])
    for R0, t0 in tried:
        out = model.refine(nearest_rotation(R0), np.asarray(t0, float).ravel())
        if best is None or out[3] < best[3]:
            best = out
    R, t, tilt, cost, A, it = best
    m = len(x0)
    rw = model.transfer(R, t, tilt, whitened=whiten is not None)
    dof = max(1, 2 * m - 8)
    s2 = (rw @ rw) / dof
    try:
        cov = s2 * np.linalg.inv(A)[:6, :6]
    except np.linalg.LinAlgError:
        cov = np.full((6, 6), np.inf)
    return PlaneFit(R, t, float(np.sqrt((rw @ rw) / max(1, m))), cov, it, model.normal(tilt))
