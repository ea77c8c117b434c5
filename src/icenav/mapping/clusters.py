"""Point-feature anomaly detection (dissertation section 6.2.2, Figure 62, eq. 24-25).

The features are split by k-means into ``k = n / N_cluster`` groups; a group whose points lie mostly
(share > ``T_cluster``) inside the ``S x S`` box around its mean is a dense knot of features on
otherwise sparse ice: an anomaly.  Evenly textured ice gives spread-out groups and no detection.
"""

from __future__ import annotations

from functools import lru_cache

import numpy as np
from numba import njit

from ..core.types import Detection


@lru_cache(maxsize=8)
def _uniforms(seed: int, n: int) -> np.ndarray:
    """The fixed uniform draws of k-means++ for ``seed`` (every call starts from the same seed, so the
    clustering of a frame does not depend on the frames before it)."""
    return np.random.default_rng(seed).random(n)


@njit(cache=True, nogil=True)
def _seed(x: np.ndarray, y: np.ndarray, u: np.ndarray) -> np.ndarray:
    """k-means++ seeding: indices of ``len(u)`` centres, the first at ``u[0] * n``, each next one where
    ``u[j]`` falls in the cumulative squared distances to the nearest centre so far."""
    n, k = len(x), len(u)
    pick = np.empty(k, np.int64)
    i = min(int(u[0] * n), n - 1)
    pick[0] = i
    d2 = (x - x[i]) ** 2 + (y - y[i]) ** 2
    cs = np.empty(n)
    for j in range(1, k):
        s = 0.0
        for q in range(n):
            s += d2[q]
            cs[q] = s
        if s <= 0:  # every point is a centre already: the rest coincide
            pick[j:] = pick[j - 1]
            break
        i = min(np.searchsorted(cs, u[j] * s, side="right"), n - 1)
        pick[j] = i
        for q in range(n):
            e = (x[q] - x[i]) ** 2 + (y[q] - y[i]) ** 2
            if e < d2[q]:
                d2[q] = e
    return pick


@njit(cache=True, nogil=True)
def _nearest(x: np.ndarray, y: np.ndarray, c: np.ndarray, labels: np.ndarray) -> None:
    """Each point's nearest centre (the first of equals)."""
    for q in range(len(x)):
        best, bj = np.inf, 0
        for j in range(c.shape[0]):
            e = (x[q] - c[j, 0]) ** 2 + (y[q] - c[j, 1]) ** 2
            if e < best:
                best, bj = e, j
        labels[q] = bj


@njit(cache=True, nogil=True)
def _lloyd(x: np.ndarray, y: np.ndarray, c: np.ndarray, max_iter: int, eps: float) -> np.ndarray:
    """Lloyd's iterations from centres ``c`` (updated in place) until no centre moves ``eps``; the
    labels of the final centres.  An empty cluster keeps its centre."""
    n, k = len(x), c.shape[0]
    labels = np.empty(n, np.int64)
    cnt, sx, sy = np.empty(k), np.empty(k), np.empty(k)
    for _ in range(max_iter):
        _nearest(x, y, c, labels)
        cnt[:] = 0.0
        sx[:] = 0.0
        sy[:] = 0.0
        for q in range(n):
            j = labels[q]
            cnt[j] += 1.0
            sx[j] += x[q]
            sy[j] += y[q]
        moved = 0.0
        for j in range(k):
            if cnt[j] > 0:
                nx, ny = sx[j] / cnt[j], sy[j] / cnt[j]
                moved = max(moved, (nx - c[j, 0]) ** 2 + (ny - c[j, 1]) ** 2)
                c[j, 0], c[j, 1] = nx, ny
        if moved < eps * eps:
            break
    _nearest(x, y, c, labels)
    return labels


def kmeans(points: np.ndarray, k: int, seed: int = 0, max_iter: int = 20, eps: float = 1.0) -> tuple[np.ndarray, np.ndarray]:
    """(labels (N,), centres (k, 2)) of Lloyd's k-means from k-means++ seeding (Arthur & Vassilvitskii
    2007: each next centre drawn with probability proportional to the squared distance to the nearest
    centre so far); deterministic in ``seed``.  Stops when no centre moves ``eps`` px (the anomaly box
    is S = 30 px) or after ``max_iter`` iterations.  Compiled loops over 2-D points in float64: 1.3 ms
    a frame on the bench frames against 3.4 ms for the numpy version it replaced and ~2x that for
    ``cv2.kmeans`` (2026-12-22; same labels on 93 of their 94 frames with k >= 2, the other differing
    where numpy's float32 distances tied)."""
    p = np.asarray(points, np.float32).reshape(-1, 2)
    x, y = p[:, 0].astype(np.float64), p[:, 1].astype(np.float64)
    pick = _seed(x, y, _uniforms(seed, max(64, 1 << (k - 1).bit_length()))[:k])
    c = np.column_stack([x[pick], y[pick]])
    labels = _lloyd(x, y, c, max_iter, eps)
    return labels, c.astype(np.float32)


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
