"""The epipolar constraint ``x1^T [t]x R x0 = 0`` (normalised points, camera point map X1 = R X0 + t):
Sampson errors, and a rotation and translation direction refined to it.

The constraint holds whatever each point's depth, which the plane model's ``R + t n^T / d`` does not:
over relief (a 0.45 m ice deformation next to a camera on a 0.4 m lever arm, turning on the spot:
35 mm of translation per 5 deg) the plane's transfer error takes part of the relief's parallax into
the rotation, and the epipolar one cannot.  (Hartley and Zisserman, *Multiple View Geometry*, 2nd
ed., eq. 11.9 for the Sampson distance.)
"""

from __future__ import annotations

import numpy as np

from .plane import exp_so3, hat


def sampson_errors(E: np.ndarray, x0: np.ndarray, x1: np.ndarray) -> np.ndarray:
    """Signed first-order distances of the pairs (x0, x1) (N x 2 normalised) to the epipolar model
    ``E``: ``x1^T E x0 / |(E x0)_12, (E^T x1)_12|``.  Squared, Sampson's distance."""
    X0 = np.column_stack([x0, np.ones(len(x0))])
    X1 = np.column_stack([x1, np.ones(len(x1))])
    Ex0, Etx1 = X0 @ E.T, X1 @ E
    r = np.einsum("ij,ij->i", X1, Ex0)
    return r / np.sqrt(Ex0[:, 0] ** 2 + Ex0[:, 1] ** 2 + Etx1[:, 0] ** 2 + Etx1[:, 1] ** 2 + 1e-30)


def _tangent_basis(t: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    a = np.array([1.0, 0.0, 0.0]) if abs(t[0]) < 0.9 else np.array([0.0, 1.0, 0.0])
    b1 = np.cross(t, a)
    b1 /= np.linalg.norm(b1)
    return b1, np.cross(t, b1)


def refine_epipolar(R: np.ndarray, t: np.ndarray, x0: np.ndarray, x1: np.ndarray, iterations: int = 10,
                    robust: float = 2.5) -> tuple[np.ndarray, np.ndarray, float, np.ndarray]:
    """R and the direction of t (its length kept) that minimise the Sampson errors of x0 -> x1, by
    Gauss-Newton from (R, t) (rotation vector left-multiplied, t moved on its sphere), the residuals
    weighted by Cauchy's kernel at ``robust`` robust sds (wild tracks of a moving animal, a shadow).
    Returns (R, t, rms Sampson error in normalised units, 3 x 3 covariance of the rotation vector
    (left-multiplied) from the residuals).
    ``t`` must not be zero; a direction the points cannot tell (too little parallax) stays near
    where it started (least-squares minimum-norm steps)."""
    R = np.asarray(R, float).copy()
    L = float(np.linalg.norm(t))
    u = np.asarray(t, float) / L

    def errors(p, u, b1, b2):
        v = u + p[3] * b1 + p[4] * b2
        v /= np.linalg.norm(v)
        return sampson_errors(hat(v) @ exp_so3(p[:3]) @ R, x0, x1)

    for _ in range(iterations):
        b1, b2 = _tangent_basis(u)
        r = errors(np.zeros(5), u, b1, b2)
        J = np.empty((len(r), 5))
        for k in range(5):
            d = np.zeros(5)
            d[k] = 1e-7
            J[:, k] = (errors(d, u, b1, b2) - r) / 1e-7
        s = 1.4826 * np.median(np.abs(r)) + 1e-15
        w = 1.0 / np.sqrt(1.0 + (r / (robust * s)) ** 2)  # Cauchy
        step = np.linalg.lstsq(J * w[:, None], -r * w, rcond=None)[0]
        R = exp_so3(step[:3]) @ R
        u = u + step[3] * b1 + step[4] * b2
        u /= np.linalg.norm(u)
        if np.linalg.norm(step) < 1e-10:
            break
    # covariance of the rotation vector from the last Gauss-Newton step's normal equations
    JW = J * w[:, None]
    s2 = float(np.sum((r * w) ** 2)) / max(len(r) - 5, 1)
    cov = s2 * np.linalg.pinv(JW.T @ JW)[:3, :3]
    r = sampson_errors(hat(u) @ R, x0, x1)
    return R, u * L, float(np.sqrt(np.mean(r ** 2))), cov
