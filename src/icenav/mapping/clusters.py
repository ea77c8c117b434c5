"""Point-feature anomaly detection (dissertation section 6.2.2, Figure 62, eq. 24-25).

The features are split by k-means into ``k = n / N_cluster`` groups; a group whose points lie mostly
(share > ``T_cluster``) inside the ``S x S`` box around its mean is a dense knot of features on
otherwise sparse ice: an anomaly.  Evenly textured ice gives spread-out groups and no detection.
"""

from __future__ import annotations

import cv2
import numpy as np

from ..core.types import Detection


def kmeans(points: np.ndarray, k: int, seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """(labels (N,), centres (k, 2)) of k-means++ on ``points``; deterministic in ``seed``."""
    cv2.setRNGSeed(seed)
    crit = (cv2.TERM_CRITERIA_EPS | cv2.TERM_CRITERIA_MAX_ITER, 20, 1.0)  # centres settled to 1 px (the box is S = 30 px)
    _, labels, centres = cv2.kmeans(np.asarray(points, np.float32), k, None, crit, 1, cv2.KMEANS_PP_CENTERS)
    return labels.ravel(), centres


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
