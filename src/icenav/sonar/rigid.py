"""Weighted least-squares rigid motion in 2-D (dissertation eq. 28-37) and a vectorised RANSAC.

``fit_rigid`` minimises ``sum w_i |R p_i + t - q_i|^2``: weighted centroids, ``S = X W Y^T`` of the
centred points, ``S = U Sigma V^T``, ``R = V diag(1, det(V U^T)) U^T``, ``t = q_bar - R p_bar``.
Two correspondences determine a 2-D rigid motion, so RANSAC samples pairs.
"""

from __future__ import annotations

import numpy as np


def fit_rigid(p: np.ndarray, q: np.ndarray, w: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
    """(R (d x d), t (d,)) with ``q ~ R p + t`` for (n, d) point sets, optional weights (n,)."""
    p, q = np.asarray(p, float), np.asarray(q, float)
    w = np.ones(len(p)) if w is None else np.asarray(w, float)
    sw = w.sum()
    pb = (w[:, None] * p).sum(0) / sw
    qb = (w[:, None] * q).sum(0) / sw
    X, Y = (p - pb).T, (q - qb).T
    S = (X * w) @ Y.T  # X W Y^T without forming the n x n W
    U, _, Vt = np.linalg.svd(S)
    V = Vt.T
    D = np.eye(p.shape[1])
    D[-1, -1] = np.sign(np.linalg.det(V @ U.T)) or 1.0
    R = V @ D @ U.T
    return R, qb - R @ pb


def _pair_models(p: np.ndarray, q: np.ndarray, i: np.ndarray, j: np.ndarray):
    """Rigid models (angle, t) from K point pairs at once (closed form of the 2-point fit)."""
    dp = p[j] - p[i]
    dq = q[j] - q[i]
    ang = np.arctan2(dq[:, 1], dq[:, 0]) - np.arctan2(dp[:, 1], dp[:, 0])
    c, s = np.cos(ang), np.sin(ang)
    pm = 0.5 * (p[i] + p[j])
    qm = 0.5 * (q[i] + q[j])
    t = qm - np.column_stack([c * pm[:, 0] - s * pm[:, 1], s * pm[:, 0] + c * pm[:, 1]])
    return c, s, t


def hypotheses_needed(share: float, confidence: float) -> float:
    """RANSAC hypotheses (2-point samples) that contain an all-inlier pair with probability
    ``confidence`` when ``share`` of the points are inliers."""
    if share >= 1.0:
        return 1.0
    if share <= 0.0 or confidence >= 1.0:
        return float("inf")
    return float(np.log(1 - confidence) / np.log(1 - share * share))


def ransac_rigid(p: np.ndarray, q: np.ndarray, threshold: float, iterations: int = 300,
                 rng: np.random.Generator | None = None, w: np.ndarray | None = None,
                 confidence: float = 0.9999, chunk: int = 50):
    """Best 2-D rigid model by RANSAC on pairs, refitted by weighted least squares on its inliers.

    Returns (R, t, inlier mask).  ``threshold`` is the inlier residual (same units as the points).
    At most ``iterations`` hypotheses, scored ``chunk`` at a time; it stops once the best inlier share
    so far says an all-inlier pair would have been drawn with probability ``confidence`` (the usual
    adaptive count, ``hypotheses_needed``).
    """
    n = len(p)
    if n < 2:
        return np.eye(2), np.zeros(2), np.zeros(n, bool)
    rng = rng or np.random.default_rng(0)
    i = rng.integers(0, n, iterations)
    j = rng.integers(0, n - 1, iterations)
    j = j + (j >= i)
    # reject degenerate pairs (too close to define an angle)
    sep = np.linalg.norm(p[j] - p[i], axis=1)
    keep = sep > 4 * threshold
    if not keep.any():
        keep[:] = True
    c, s, t = _pair_models(p, q, i[keep], j[keep])
    px, py = p[:, 0][None, :], p[:, 1][None, :]
    t2 = threshold * threshold
    best_count, mask = -1, None
    for a in range(0, len(c), chunk):
        b = slice(a, a + chunk)
        rx = c[b, None] * px - s[b, None] * py + t[b, :1] - q[:, 0][None, :]
        ry = s[b, None] * px + c[b, None] * py + t[b, 1:] - q[:, 1][None, :]
        inl = rx * rx + ry * ry < t2
        counts = inl.sum(1)
        k = int(np.argmax(counts))
        if counts[k] > best_count:
            best_count, mask = int(counts[k]), inl[k]
        if a + chunk >= hypotheses_needed(best_count / n, confidence):
            break
    for _ in range(3):  # refit on the inliers, re-collect
        if mask.sum() < 2:
            break
        R, tt = fit_rigid(p[mask], q[mask], None if w is None else w[mask])
        res = np.linalg.norm(p @ R.T + tt - q, axis=1)
        new = res < threshold
        if np.array_equal(new, mask):
            break
        mask = new
    if mask.sum() < 2:
        return np.eye(2), np.zeros(2), mask
    R, tt = fit_rigid(p[mask], q[mask], None if w is None else w[mask])
    return R, tt, mask
