"""Each track's uncertainty from the texture around it: the aperture problem of Lucas-Kanade.

LK solves for a track's displacement from the image gradients in its window; their structure tensor
``G = sum [gx^2, gx gy; gx gy, gy^2]`` is the information the window holds, and the displacement's
error covariance is ``sigma^2 G^-1`` (Lucas and Kanade 1981; Shi and Tomasi 1994 chose features by
its smaller eigenvalue).  Along an edge or a stripe one eigenvalue is near zero: the track slides along
it where its start put it.  A forward camera looking along the platelet ice's dunes sees them as
horizontal stripes, and there (rendered flat platelet, frames 100-140) the tracks were 4.7 px off along
the stripes and 0.8 px across them, for 1-2 px of true motion: weighting both directions alike let
the along-stripe errors, which all lean the same way, set the fit's yaw.

``whitening`` turns each track's tensor into a symmetric 2 x 2 matrix ``W`` with ``W^T W`` its
information ``(G^-1 + lam I)^-1``: ``lam`` is a floor on either direction's variance (``floor``
times the median track's mean variance: relief, light and the model's own errors are there however
strong the texture), and the matrices are scaled so that the information is 1 on average (the
plane fit's priors are weighed against residuals in pixels).  Pure numpy / OpenCV, no I/O.
"""

from __future__ import annotations

import cv2
import numpy as np


def structure_tensor(gray: np.ndarray, win: int) -> np.ndarray:
    """(H, W, 3) float32: each pixel's window sums of gx^2, gx gy, gy^2 (Sobel gradients in grey levels
    per pixel, a ``win`` x ``win`` box)."""
    g = gray.astype(np.float32)
    gx = cv2.Sobel(g, cv2.CV_32F, 1, 0, ksize=3, scale=0.125)
    gy = cv2.Sobel(g, cv2.CV_32F, 0, 1, ksize=3, scale=0.125)
    out = np.empty(g.shape + (3,), np.float32)
    for k, im in enumerate((gx * gx, gx * gy, gy * gy)):
        out[..., k] = cv2.boxFilter(im, -1, (win, win), normalize=False, borderType=cv2.BORDER_REFLECT)
    return out


def _eigen(tensor: np.ndarray, pts: np.ndarray, floor: float):
    """Each point's tensor (``structure_tensor`` at ``pts``, N x 2 px, rounded to the pixel) as its two
    directions' information, floored (the ``whitening`` docstring) and scaled to 1 on average, and the
    first direction's angle."""
    h, w = tensor.shape[:2]
    ij = np.rint(np.asarray(pts, float)).astype(int)
    x, y = np.clip(ij[:, 0], 0, w - 1), np.clip(ij[:, 1], 0, h - 1)
    a, b, c = (tensor[y, x, k].astype(float) for k in range(3))
    half_tr, half_diff = 0.5 * (a + c), 0.5 * (a - c)
    rad = np.sqrt(half_diff ** 2 + b ** 2)
    v1 = 1.0 / np.maximum(half_tr + rad, 1e-12)  # variances along the eigenvectors, v1 <= v2
    v2 = 1.0 / np.maximum(half_tr - rad, 1e-12)
    lam = floor * float(np.median(0.5 * (v1 + v2)))
    i1, i2 = 1.0 / (v1 + lam), 1.0 / (v2 + lam)
    mean = float(np.mean(0.5 * (i1 + i2)))
    return i1 / mean, i2 / mean, 0.5 * np.arctan2(2.0 * b, a - c)


def _symmetric(d1: np.ndarray, d2: np.ndarray, theta: np.ndarray) -> np.ndarray:
    """(N, 3) rows (m00, m01, m11) of ``V diag(d1, d2) V^T``, V the rotation by ``theta``."""
    cs, sn = np.cos(theta), np.sin(theta)
    return np.column_stack([d1 * cs * cs + d2 * sn * sn, (d1 - d2) * sn * cs, d1 * sn * sn + d2 * cs * cs])


def whitening(tensor: np.ndarray, pts: np.ndarray, floor: float) -> np.ndarray:
    """(N, 3) rows (w00, w01, w11) of each point's whitening matrix, from ``tensor``
    (``structure_tensor``) at ``pts`` (N x 2, px of that image, rounded to the pixel)."""
    if len(pts) == 0:
        return np.empty((0, 3))
    i1, i2, theta = _eigen(tensor, pts, floor)
    return _symmetric(np.sqrt(i1), np.sqrt(i2), theta)

