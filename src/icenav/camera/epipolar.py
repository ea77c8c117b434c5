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
    return _sampson_jacobian(E, [], _homogeneous(x0), _homogeneous(x1))[0]


def sampson_jacobian(E: np.ndarray, dEs: list[np.ndarray], x0: np.ndarray, x1: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Sampson errors of ``E`` (as :func:`sampson_errors`) and their derivatives (N x len(dEs)) along
    the directions ``dEs`` of E: with ``n = x1^T E x0`` and ``D`` the squared norm of the first two
    entries of ``E x0`` and ``E^T x1``, ``dr = dn / sqrt(D) - n dD / (2 D^1.5)``."""
    return _sampson_jacobian(E, dEs, _homogeneous(x0), _homogeneous(x1))


def _homogeneous(x: np.ndarray) -> np.ndarray:
    return np.column_stack([x, np.ones(len(x))])


def _sampson_jacobian(E, dEs, X0, X1):
    Ex0, Etx1 = X0 @ E.T, X1 @ E
    n = np.einsum("ij,ij->i", X1, Ex0)
    D = Ex0[:, 0] ** 2 + Ex0[:, 1] ** 2 + Etx1[:, 0] ** 2 + Etx1[:, 1] ** 2 + 1e-30
    sD = np.sqrt(D)
    J = np.empty((len(X0), len(dEs)))
    for k, dE in enumerate(dEs):
        dEx0, dEtx1 = X0 @ dE.T, X1 @ dE
        dn = np.einsum("ij,ij->i", X1, dEx0)
        dD = 2.0 * (Ex0[:, 0] * dEx0[:, 0] + Ex0[:, 1] * dEx0[:, 1] + Etx1[:, 0] * dEtx1[:, 0] + Etx1[:, 1] * dEtx1[:, 1])
        J[:, k] = dn / sD - n * dD / (2.0 * D * sD)
    return n / sD, J


def _tangent_basis(t: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Two unit vectors orthogonal to the unit ``t`` and to each other (3-vector crosses written out:
    ``np.cross`` cost a fifth of a refit)."""
    x, y, z = (float(v) for v in t)
    b1 = np.array([0.0, z, -y]) if abs(x) < 0.9 else np.array([-z, 0.0, x])  # t x e_x, or t x e_y
    b1 /= np.linalg.norm(b1)
    return b1, np.array([y * b1[2] - z * b1[1], z * b1[0] - x * b1[2], x * b1[1] - y * b1[0]])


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

    X0, X1 = _homogeneous(x0), _homogeneous(x1)
    for _ in range(iterations):
        b1, b2 = _tangent_basis(u)
        # E = [v]x exp(w) R with v = (u + p3 b1 + p4 b2) / |.|: at the current estimate dE/dw_k =
        # [u]x [e_k]x R, and dE/dp = [b]x R (b is orthogonal to u, so the normalisation has no first-order term)
        U = hat(u)
        dEs = [U @ hat(e) @ R for e in np.eye(3)] + [hat(b1) @ R, hat(b2) @ R]
        r, J = _sampson_jacobian(U @ R, dEs, X0, X1)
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
