"""A wide Gaussian blur at a fraction of the cost: the blurred image holds no detail finer than its
sigma, so it is computed on a copy shrunk by an area average and enlarged back by linear
interpolation.  Used where a frame is divided by its own blur (sigma 10-20 px) to take out lighting."""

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
    h, w = big.shape[:2]  # multiples of f
    small = cv2.resize(big, (w // f, h // f), interpolation=cv2.INTER_AREA)
    # the area average already blurred by a box of f px (variance (f^2 - 1) / 12): take it off
    s = np.sqrt(max(sigma ** 2 - (f * f - 1) / 12.0, 0.25)) / f
    out = cv2.resize(cv2.GaussianBlur(small, (0, 0), s), (w, h), interpolation=cv2.INTER_LINEAR)
    return out[pad:pad + h0, pad:pad + w0]
