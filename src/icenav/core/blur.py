"""A wide Gaussian blur at a fraction of the cost: the blurred image holds no detail finer than its
sigma, so it is computed on a copy shrunk by an area average and enlarged back by linear
interpolation.  ``wide_blur``: where a frame is divided by its own blur (sigma 10-20 px) to take out
lighting; ``half_res_gaussian``: the mapping's brightness background (sigma 6 px)."""

from __future__ import annotations

import cv2
import numpy as np

#: shrink while sigma stays at least this many pixels of the shrunk copy
MIN_SIGMA_PX = 4.0


def wide_blur(img: np.ndarray, sigma: float) -> np.ndarray:
    """``cv2.GaussianBlur(img, (0, 0), sigma)`` (float32 in, float32 out) to within ~0.1 % of the
    image level for sigma >= 8 px; below that, exactly that call."""
    f = 1
    while sigma / (2 * f) >= MIN_SIGMA_PX and f < 8:
        f *= 2
    if f == 1:
        return cv2.GaussianBlur(img, (0, 0), sigma)
    # pad as GaussianBlur would (reflected about the edge pixels), so the shrunk copy's own border
    # handling falls outside the frame
    pad = f * int(np.ceil(3 * sigma / f))
    h0, w0 = img.shape[:2]
    big = cv2.copyMakeBorder(img, pad, pad + (-h0) % f, pad, pad + (-w0) % f, cv2.BORDER_REFLECT_101)
    # the area average already blurred by a box of f px (variance (f^2 - 1) / 12): take it off (not the
    # interpolation's, see ``resampled_variance``: the camera's flattening was measured this way)
    out = shrunk_gaussian(big, sigma, f, (f * f - 1) / 12.0)
    return out[pad:pad + h0, pad:pad + w0]


def resampled_variance(f: int) -> float:
    """px^2 of blur that shrinking by an ``f`` x ``f`` area average and enlarging back by linear
    interpolation add between them: the box's (f^2 - 1) / 12 and the interpolation's (2 f^2 + 1) / 12
    (two-point weights a, 1 - a at the f output phases), f^2 / 4 in all."""
    return f * f / 4.0


def shrunk_gaussian(img: np.ndarray, sigma: float, f: int, taken_off: float) -> np.ndarray:
    """A Gaussian of ``sigma`` px computed on a copy shrunk ``f`` times by area averaging and enlarged
    back to ``img``'s size by linear interpolation; ``taken_off`` px^2 of the blur is left to the
    resampling (``resampled_variance``)."""
    h, w = img.shape[:2]
    small = cv2.resize(img, (w // f, h // f), interpolation=cv2.INTER_AREA)
    s = np.sqrt(max(sigma ** 2 - taken_off, 0.25)) / f
    return cv2.resize(cv2.GaussianBlur(small, (0, 0), s), (w, h), interpolation=cv2.INTER_LINEAR)


def half_res_gaussian(img: np.ndarray, sigma: float) -> np.ndarray:
    """``cv2.GaussianBlur(img, (0, 0), sigma)`` for sigma >= 4 px at a fifth of its cost: at half
    resolution, the resampling's own 1 px^2 taken off (an impulse's width, averaged over the four phases
    of the half grid, comes out 0.5 % wide; taking off more or less made the mapping's brightness cue
    worse: max z error 0.02 at 1 px^2, 0.04 at 0.9 or 1.1, 0.27 at the box's 1/4 alone).  No padding:
    the caller pads (the brightness cue reflects about the edge points)."""
    h, w = img.shape[:2]
    if sigma < MIN_SIGMA_PX or h < 8 or w < 8:
        return cv2.GaussianBlur(img, (0, 0), sigma)
    return shrunk_gaussian(img, sigma, 2, resampled_variance(2))
