"""Dense refinement of a frame pair's image motion (enhanced correlation coefficient, Evangelidis and
Psarakis 2008, ``cv2.findTransformECC``).

On faint ice (first-year: 3 % albedo contrast) sparse Lucas-Kanade windows cannot follow the larger
image motions: measured on rendered yaw-only first-year pairs, tracks moving 3-5 px were found at a
third of their motion and 2-3 px at 0.7-0.8, so the plane fit of their RANSAC inliers under-turned by
5-6 % (multi-year 4 %), whatever the iterations, pyramid, flattening width or a re-track from the first
fit.  Aligning the whole flattened frame integrates the texture of every pixel: the same pairs then
turn within 0.7 % (multi-year 0.1 %, platelet 0.01 %).

``dense_image`` makes the frame ECC works on (grey, half size, divided by its own blur so the lamp
pattern, which moves with the vehicle, is gone, lightly smoothed); ``refine_homography`` refines a
pixel homography between two such frames from the sparse fit's; ``grid_tracks`` samples it as point
correspondences for the same metric plane fit the sparse tracks go through.  (Tracking the features
again from where the refined homography puts them brings the bias back: -5.9 % on the same pairs.  The
LK minimum itself is biased on faint ice, not only its convergence.)
"""

from __future__ import annotations

import cv2
import numpy as np

from ..core.blur import wide_blur


def dense_image(img: np.ndarray, scale: float, flatten_sigma: float, smooth: float = 0.4) -> np.ndarray:
    """float32 frame for ECC: grey, resized by ``scale``, divided by its blur of ``flatten_sigma``
    (full-frame px), smoothed by ``smooth`` px (of the resized frame)."""
    g = cv2.cvtColor(img, cv2.COLOR_BGR2GRAY) if img.ndim == 3 else img
    f = g.astype(np.float32)
    if scale != 1.0:
        f = cv2.resize(f, None, fx=scale, fy=scale, interpolation=cv2.INTER_AREA)
    if flatten_sigma > 0:
        f = f / (wide_blur(f, flatten_sigma * scale) + 1.0)
    if smooth > 0:
        f = cv2.GaussianBlur(f, (0, 0), smooth)
    return f


def scaled_homography(H: np.ndarray, s: float) -> np.ndarray:
    """A full-frame pixel homography expressed in a frame resized by ``s`` (pixel centres kept)."""
    S = np.array([[s, 0, 0.5 * s - 0.5], [0, s, 0.5 * s - 0.5], [0, 0, 1.0]])
    return S @ H @ np.linalg.inv(S)


def refine_homography(d0: np.ndarray, d1: np.ndarray, H0: np.ndarray, scale: float, mask: np.ndarray | None,
                      iterations: int, eps: float) -> tuple[np.ndarray | None, float]:
    """Full-frame pixel homography ``x1 ~ H x0`` refined by ECC between dense frames ``d0`` and ``d1``
    (both from ``dense_image`` with ``scale``), started from ``H0``; ``mask``: uint8 of ``d0``'s size,
    non-zero where pixels count.  Returns (H or None when ECC fails, its correlation coefficient)."""
    # findTransformECC warps the input (d1) onto the template (d0): template(x) ~ input(W x)
    W = scaled_homography(np.asarray(H0, float), scale).astype(np.float32)
    W /= W[2, 2]
    try:
        rho, W = cv2.findTransformECC(d0, d1, W, cv2.MOTION_HOMOGRAPHY,
                                      (cv2.TERM_CRITERIA_EPS | cv2.TERM_CRITERIA_COUNT, iterations, eps), mask, 1)
    except cv2.error:  # no convergence, or a singular update
        return None, 0.0
    if not np.all(np.isfinite(W)):
        return None, 0.0
    return scaled_homography(W.astype(float), 1.0 / scale), float(rho)


def grid_tracks(H: np.ndarray, width: int, height: int, step: int, border: int) -> tuple[np.ndarray, np.ndarray]:
    """(a0, a1): a regular grid of pixels (``step`` apart, ``border`` from the edges) and where ``H``
    takes them."""
    ys, xs = np.mgrid[border:height - border:step, border:width - border:step]
    a0 = np.column_stack([xs.ravel(), ys.ravel()]).astype(np.float64)
    a1 = cv2.perspectiveTransform(a0.reshape(-1, 1, 2), H).reshape(-1, 2)
    return a0, a1


def residual_tracks(d0: np.ndarray, d1: np.ndarray, H: np.ndarray, scale: float, mask: np.ndarray, step: int,
                    win: int, fb_max: float = 0.3, max_shift: float = 3.0) -> tuple[np.ndarray, np.ndarray]:
    """Where a grid of ``d0``'s pixels (``step`` px apart, in the dense frames) is in ``d1``: the
    homography ``H`` (full-frame px, as ``refine_homography`` gives it) plus the residual flow that
    Lucas-Kanade (one level, ``win`` px, forward-backward within ``fb_max`` px) finds between ``d0`` and
    ``d1`` warped by ``H``.  Over relief that flow is the parallax the homography cannot hold (at most
    ``max_shift`` px is believed).  Returns (a0, a1), full-frame px, of the grid points tracked."""
    W = scaled_homography(np.asarray(H, float), scale)
    W /= W[2, 2]
    h, w = d0.shape
    flags = cv2.WARP_INVERSE_MAP
    warped = cv2.warpPerspective(d1, W, (w, h), flags=cv2.INTER_LINEAR + flags)
    seen = cv2.warpPerspective(mask, W, (w, h), flags=cv2.INTER_NEAREST + flags)
    inside = (mask > 0) & (seen > 0)
    if not inside.any():
        return np.empty((0, 2)), np.empty((0, 2))
    lo, hi = np.percentile(d0[inside], [0.5, 99.5])
    span = max(float(hi - lo), 1e-6)

    def to8(a):
        return np.clip((a - lo) * (255.0 / span), 0, 255).astype(np.uint8)

    g0, g1 = to8(d0), to8(warped)
    ys, xs = np.mgrid[win:h - win:step, win:w - win:step]
    p = np.column_stack([xs.ravel(), ys.ravel()])
    p = p[inside[p[:, 1], p[:, 0]]].astype(np.float32).reshape(-1, 1, 2)
    if len(p) == 0:
        return np.empty((0, 2)), np.empty((0, 2))
    lk = dict(winSize=(win, win), maxLevel=0, criteria=(cv2.TERM_CRITERIA_EPS | cv2.TERM_CRITERIA_COUNT, 20, 0.005))
    q, s1, _ = cv2.calcOpticalFlowPyrLK(g0, g1, p, None, **lk)
    back, s2, _ = cv2.calcOpticalFlowPyrLK(g1, g0, q, p.copy(), flags=cv2.OPTFLOW_USE_INITIAL_FLOW, **lk)
    p, q, back = p.reshape(-1, 2), q.reshape(-1, 2), back.reshape(-1, 2)
    ok = (s1.ravel() == 1) & (s2.ravel() == 1) & (np.linalg.norm(back - p, axis=1) < fb_max)
    ok &= np.linalg.norm(q - p, axis=1) < max_shift
    q1 = cv2.perspectiveTransform(q[ok].reshape(-1, 1, 2).astype(np.float64), W).reshape(-1, 2)

    def full(a):
        return (np.asarray(a, float) + 0.5) / scale - 0.5

    return full(p[ok]), full(q1)
