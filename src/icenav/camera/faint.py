"""Whole-frame motion on faint ice, where no point feature can be tracked.

On first-year ice the texture is a fraction of a grey level per pixel under the sensor noise (the
simulator's default realism: texture std 0.4 % of the level against 2.2 % pixel noise), and the
little there is lies at large scales (blotches of 0.3-0.5 m: 60-100 px from 2.5 m).  Point tracks
see noise; flattening a frame by its own blur (what the sparse front end does against the lamp's
falloff) removes exactly those scales and leaves the lamp pattern's own residual, which does not
move with the ice (on rendered first-year pairs a whole-frame alignment of own-blur-flattened frames
found 0.46 of the motion).  Here instead:

- ``SequenceFlat``: the camera-fixed illumination pattern (lamp falloff, vignetting, backscatter)
  as the plain mean of the frames before the pair, small.  Dividing by it removes the pattern and
  keeps every scale of the ice's texture.  The frames of the pair itself are never in it (their
  own texture would pull the alignment towards no motion), and a window of whole frames, not a
  running average, lets a run resumed at any frame rebuild it exactly (``frames`` frames back).
- ``align``: on quarter-size frames (area averaging cuts the pixel noise 4x), a phase correlation
  for the start, then ECC (Evangelidis and Psarakis 2008) with a Euclidean warp: for a camera that
  faces the ice, a level vehicle's motion moves the undistorted image by a rotation about the optical
  axis and a translation, the three things it measures (x, y, yaw: the image does not show roll,
  pitch or heave apart from them at this contrast).
- ``covariance``: Gauss-Newton covariance of the three warp parameters from the aligned residual
  and the image gradients (as for Lucas-Kanade), times the area over which the smoothing
  correlates neighbouring pixels' noise.

Measured on rendered up-looking first-year frames (0.5 m/s, 2.5 m below the ice): every pair gives an
estimate; the numbers are in ``CameraOdometryParams``.  Algorithm code, no I/O.
"""

from __future__ import annotations

from collections import deque

import cv2
import numpy as np

from ..core.robust import mad_sigma


class SequenceFlat:
    """The mean of the last ``frames`` small frames before the newest two (the pair being estimated).

    ``push(key, small)`` adds a frame unless it is the one pushed last; ``flat()`` is None until
    ``min_frames`` frames are in the window."""

    def __init__(self, frames: int, min_frames: int):
        self.frames, self.min_frames = int(frames), int(min_frames)
        self._q: deque = deque()
        self._keys: deque = deque()
        self._sum: np.ndarray | None = None

    def push(self, key, small: np.ndarray) -> None:
        if self._keys and self._keys[-1] == key:
            return
        if self._sum is not None and self._sum.shape != small.shape:
            self.reset()
        s = small.astype(np.float64)
        self._q.append(s)
        self._keys.append(key)
        self._sum = s.copy() if self._sum is None else self._sum + s
        while len(self._q) > self.frames + 2:
            self._sum -= self._q.popleft()
            self._keys.popleft()

    def reset(self) -> None:
        self._q.clear()
        self._keys.clear()
        self._sum = None

    @property
    def count(self) -> int:
        """Frames in the window (those before the newest two)."""
        return max(0, len(self._q) - 2)

    def flat(self) -> np.ndarray | None:
        n = self.count
        if n < self.min_frames:
            return None
        return ((self._sum - self._q[-1] - self._q[-2]) / n).astype(np.float32)


def small_frame(img: np.ndarray, scale: float) -> np.ndarray:
    """Grey float32 frame resized by ``scale`` (area average)."""
    g = cv2.cvtColor(img, cv2.COLOR_BGR2GRAY) if img.ndim == 3 else img
    return cv2.resize(g.astype(np.float32), None, fx=scale, fy=scale, interpolation=cv2.INTER_AREA)


def flattened(small: np.ndarray, flat: np.ndarray, smooth: float) -> np.ndarray:
    """The frame's contrast against the camera-fixed pattern, ``small / flat - 1``, smoothed by
    ``smooth`` px."""
    r = small / np.maximum(flat, 1.0) - 1.0
    return cv2.GaussianBlur(r, (0, 0), smooth) if smooth > 0 else r


def contrast(d: np.ndarray, mask: np.ndarray) -> float:
    """Robust standard deviation (1.4826 MAD) of a flattened frame over the mask."""
    v = d[mask > 0]
    if v.size == 0:
        return float("inf")
    return mad_sigma(v)


def align(d0: np.ndarray, d1: np.ndarray, mask: np.ndarray, start: np.ndarray | None, iterations: int,
          eps: float, rotation: bool = True) -> tuple[np.ndarray | None, float]:
    """Euclidean warp ``W`` (2 x 3, float64) with ``d0(x) ~ d1(W x)`` and ECC's correlation
    coefficient; (None, 0) when ECC converges from no start.  ``rotation`` False: translation only.  Starts: ``start`` (a 2 x 3 warp) when
    given, else the translation of the phase-correlation peak; then no motion."""
    if start is None:
        win = cv2.createHanningWindow(d0.shape[::-1], cv2.CV_64F)
        (dx, dy), _ = cv2.phaseCorrelate(d0.astype(np.float64) * (mask > 0), d1.astype(np.float64) * (mask > 0), win)
        start = np.array([[1.0, 0.0, dx], [0.0, 1.0, dy]])
    for s0 in (start, np.eye(2, 3)):
        W = np.asarray(s0, np.float32).copy()
        if not rotation:
            W[:, :2] = np.eye(2)
        try:
            rho, W = cv2.findTransformECC(d0, d1, W, cv2.MOTION_EUCLIDEAN if rotation else cv2.MOTION_TRANSLATION,
                                          (cv2.TERM_CRITERIA_EPS | cv2.TERM_CRITERIA_COUNT, iterations, eps), mask, 1)
        except cv2.error:  # no convergence, or a singular update
            continue
        if np.all(np.isfinite(W)):
            return W.astype(np.float64), float(rho)
    return None, 0.0


def covariance(d0: np.ndarray, d1: np.ndarray, W: np.ndarray, mask: np.ndarray, smooth: float,
               rotation: bool = True) -> np.ndarray:
    """3 x 3 covariance of the warp's (angle rad, tx px, ty px): sigma^2 (J^T J)^-1 over the masked
    pixels, with J the warped frame's gradient times the warp's derivatives, sigma^2 the residual
    variance after a gain and offset fit, times ``4 pi smooth^2`` (at least 1), the area of
    neighbouring pixels the smoothing makes share one noise sample.  ``rotation`` False: the warp was
    a translation (the angle's row and column are 0)."""
    h, w = d0.shape
    d1w = cv2.warpAffine(d1, W.astype(np.float32), (w, h), flags=cv2.INTER_LINEAR | cv2.WARP_INVERSE_MAP)
    gx = cv2.Sobel(d1w, cv2.CV_32F, 1, 0, ksize=3, scale=0.125)
    gy = cv2.Sobel(d1w, cv2.CV_32F, 0, 1, ksize=3, scale=0.125)
    m = mask > 0
    m[:2, :] = m[-2:, :] = False
    m[:, :2] = m[:, -2:] = False
    a0, a1 = d0[m].astype(np.float64), d1w[m].astype(np.float64)
    A = np.column_stack([a0, np.ones_like(a0)])
    coef, *_ = np.linalg.lstsq(A, a1, rcond=None)
    e = a1 - A @ coef
    n = e.size
    s2 = float(e @ e) / max(1, n - 5)
    ys, xs = np.nonzero(m)
    # derivative of W x with respect to (angle, tx, ty), expressed in the warped frame's axes: the
    # gradient of d1 at W x pulled back through the rotation is the gradient of d1w
    c, s = W[0, 0], W[1, 0]
    gxw, gyw = gx[m].astype(np.float64), gy[m].astype(np.float64)
    # gradient of d1 at W x, in d1's axes: R (gradient of d1w)
    g1x, g1y = c * gxw - s * gyw, s * gxw + c * gyw
    dxa = -s * xs - c * ys
    dya = c * xs - s * ys
    J = np.column_stack([g1x * dxa + g1y * dya, g1x, g1y])
    k = slice(0, 3) if rotation else slice(1, 3)
    cov = np.zeros((3, 3))
    try:
        cov[k, k] = s2 * np.linalg.inv(J[:, k].T @ J[:, k])
    except np.linalg.LinAlgError:
        return np.full((3, 3), np.inf)
    return cov * max(1.0, 4.0 * np.pi * smooth * smooth)
