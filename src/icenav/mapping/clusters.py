"""Point-feature anomaly detection (dissertation section 6.2.2, Figure 62, eq. 24-25).

The features are split by k-means into ``k = n / N_cluster`` groups; a group whose points lie mostly
(share > ``T_cluster``) inside the ``S x S`` box around its mean is a dense knot of features on
otherwise sparse ice: an anomaly.  Evenly textured ice gives spread-out groups and no detection.
"""

from __future__ import annotations

from functools import lru_cache

import numpy as np

from ..core.types import Detection


@lru_cache(maxsize=8)
def _uniforms(seed: int, n: int) -> np.ndarray:
    """The fixed uniform draws of k-means++ for ``seed`` (every call starts from the same seed, so the
    clustering of a frame does not depend on the frames before it)."""
    return np.random.default_rng(seed).random(n)


def kmeans(points: np.ndarray, k: int, seed: int = 0, max_iter: int = 20, eps: float = 1.0) -> tuple[np.ndarray, np.ndarray]:
    """(labels (N,), centres (k, 2)) of Lloyd's k-means from k-means++ seeding (Arthur & Vassilvitskii
    2007: each next centre drawn with probability proportional to the squared distance to the nearest
    centre so far); deterministic in ``seed``.  Stops when no centre moves ``eps`` px (the anomaly box
    is S = 30 px) or after ``max_iter`` iterations.  Written for 2-D points with numpy: an assignment
    is one (N, 3) x (3, k) product, ~0.35 ms at 2000 points and k = 100 against ``cv2.kmeans``' 0.8 ms
    per iteration (its per-pair distance loop); 10-11 ms a frame of 2000 features against 18
    (bench_mapping frames, 2026-12-21), the seeding's Python loop being 3.4 ms of it (2026-12-22)."""
    p = np.asarray(points, np.float32).reshape(-1, 2)
    n = len(p)
    u = _uniforms(seed, max(64, 1 << (k - 1).bit_length()))[:k]
    x, y = p[:, 0].astype(np.float64), p[:, 1].astype(np.float64)
    i = min(int(u[0] * n), n - 1)
    pick = [i]
    d2 = (x - x[i]) ** 2 + (y - y[i]) ** 2
    cs, dx, dy = np.empty(n), np.empty(n), np.empty(n)  # reused: the loop is numpy-call bound
    for j in range(1, k):
        np.cumsum(d2, out=cs)
        if cs[-1] <= 0:  # every point is a centre already: the rest coincide
            pick += [pick[-1]] * (k - j)
            break
        i = min(int(np.searchsorted(cs, u[j] * cs[-1], side="right")), n - 1)
        pick.append(i)
        np.subtract(x, x[i], out=dx)
        np.multiply(dx, dx, out=dx)
        np.subtract(y, y[i], out=dy)
        np.multiply(dy, dy, out=dy)
        np.add(dx, dy, out=dx)
        np.minimum(d2, dx, out=d2)
    c = p[pick].astype(np.float64)
    ph = np.column_stack([p, np.ones(n, np.float32)])  # |p - c|^2 = |p|^2 + [p, 1] . [-2c, |c|^2]

    d = np.empty((n, k), np.float32)  # reused: a fresh 0.8 MB array each iteration costs its page faults

    def nearest(c):  # float32: ~0.06 px^2 resolution at 640 px, ample for the nearest centre
        np.matmul(ph, np.vstack([-2.0 * c.T, (c * c).sum(1)]).astype(np.float32), out=d)
        return d.argmin(1)

    for _ in range(max_iter):
        labels = nearest(c)
        cnt = np.bincount(labels, minlength=k)
        sx = np.bincount(labels, x, minlength=k)
        sy = np.bincount(labels, y, minlength=k)
        full = cnt > 0  # an empty cluster keeps its centre
        new = c.copy()
        new[full, 0] = sx[full] / cnt[full]
        new[full, 1] = sy[full] / cnt[full]
        moved = float(((new - c) ** 2).sum(1).max())
        c = new
        if moved < eps * eps:
            break
    return nearest(c), c.astype(np.float32)


def dense_clusters(points: np.ndarray, n_cluster: int, box: int, t_cluster: float, min_points: int = 5,
                   seed: int = 0) -> list[Detection]:
    """The clusters that are anomalies, as detections (box: around the cluster's points inside its
    S x S box)."""
    pts = np.asarray(points, np.float32).reshape(-1, 2)
    k = len(pts) // n_cluster
    if k < 1:
        return []
    labels, centres = kmeans(pts, k, seed) if k > 1 else (np.zeros(len(pts), int), pts.mean(0, keepdims=True))
    labels = labels.astype(int)
    half = box / 2.0
    inside = np.all(np.abs(pts - centres[labels]) <= half, axis=1)
    size = np.bincount(labels, minlength=k)
    share = np.bincount(labels, inside.astype(float), minlength=k) / np.maximum(size, 1)
    out = []
    for j in np.flatnonzero((size >= min_points) & (share > t_cluster)):
        mine = pts[(labels == j) & inside]  # the knot itself, not the cluster's stragglers
        x0, y0 = np.floor(mine.min(0)).astype(int)
        x1, y1 = np.ceil(mine.max(0)).astype(int)
        outline = np.array([[x0, y0], [x1, y0], [x1, y1], [x0, y1]], float)
        out.append(Detection("features", (int(x0), int(y0), int(x1 - x0 + 1), int(y1 - y0 + 1)),
                             (float(centres[j][0]), float(centres[j][1])), float((x1 - x0 + 1) * (y1 - y0 + 1)),
                             outline, score=float(share[j]), evidence=("features",)))
    return out
