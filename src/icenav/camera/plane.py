"""Camera motion over a known plane: ``x1 ~ (R + t n^T / d) x0`` with the ice plane's normal ``n`` and
distance ``d`` known in the first camera frame (from the altitude and the camera mounting).

Decomposing a homography (Malis and Vargas 2007, OpenCV's ``decomposeHomographyMat``) re-estimates the
normal from the image; with little translation (turning on the spot, hovering) that normal is noise
and the decomposition picks the wrong branch.  Here the normal is not a free parameter: rotation and
metric translation (6 values) are fitted to the tracked points by Gauss-Newton on the transfer error,
started from every decomposition branch and from the pure rotation, and the best fit is kept.  Its
covariance follows from the Jacobian and the residual spread.  numpy only.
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


def _residual(R, t, X0, x1, n, d):
    H = R + np.outer(t, n) / d
    p = X0 @ H.T
    return (p[:, :2] / p[:, 2:3] - x1).ravel()


def _refine(R, t, X0, x1, n, d, iterations=15, eps=1e-7):
    r = _residual(R, t, X0, x1, n, d)
    cost = r @ r
    lam = 1e-6
    it = 0
    J = None
    for it in range(1, iterations + 1):
        J = np.empty((r.size, 6))
        for k in range(6):
            dw = np.zeros(3)
            dt = np.zeros(3)
            (dw if k < 3 else dt)[k % 3] = eps
            J[:, k] = (_residual(R @ exp_so3(dw), t + dt, X0, x1, n, d) - r) / eps
        A = J.T @ J
        g = J.T @ r
        while True:
            try:
                step = -np.linalg.solve(A + lam * np.diag(np.diag(A) + 1e-12), g)
            except np.linalg.LinAlgError:
                return R, t, cost, J, it
            R2, t2 = R @ exp_so3(step[:3]), t + step[3:]
            r2 = _residual(R2, t2, X0, x1, n, d)
            c2 = r2 @ r2
            if c2 <= cost:
                break
            lam *= 10
            if lam > 1e6:
                return R, t, cost, J, it
        done = cost - c2 < 1e-12 * max(cost, 1e-30) or np.abs(step).max() < 1e-10
        R, t, r, cost = R2, t2, r2, c2
        lam = max(lam / 10, 1e-9)
        if done:
            break
    return R, t, cost, J, it


def fit_plane_motion(x0: np.ndarray, x1: np.ndarray, n: np.ndarray, d: float, starts: list[tuple[np.ndarray, np.ndarray]]) -> PlaneFit:
    """Fit (R, t) to normalised points ``x0 -> x1`` (N x 2) over the plane ``n . X = d`` of camera 0.
    ``starts``: initial (R, t) guesses; the pure rotation is always tried too."""
    X0 = np.column_stack([x0, np.ones(len(x0))])
    n = np.asarray(n, float) / np.linalg.norm(n)
    best = None
    tried = list(starts) + [(starts[0][0] if starts else np.eye(3), np.zeros(3))]
    for R0, t0 in tried:
        R, t, cost, J, it = _refine(nearest_rotation(R0), np.asarray(t0, float).ravel(), X0, x1, n, d)
        if best is None or cost < best[2]:
            best = (R, t, cost, J, it)
    R, t, cost, J, it = best
    dof = max(1, 2 * len(x0) - 6)
    s2 = cost / dof
    try:
        cov = s2 * np.linalg.inv(J.T @ J)
    except np.linalg.LinAlgError:
        cov = np.full((6, 6), np.inf)
    return PlaneFit(R, t, float(np.sqrt(cost / max(1, len(x0)))), cov, it)
