"""Point-cover texture (dissertation section 6.2.1, Figure 61).

Each feature covers a disc of radius ``r``; texture is the share of the image inside at least one disc
(the text's union; the pseudo code's ``and`` of the two detectors' masks reads as a slip).  Many,
evenly spread features give a high value; few features, or many packed around one object, a low one.
"""

from __future__ import annotations

import math
from functools import lru_cache

import numpy as np
from numba import njit


@lru_cache(maxsize=8)
def disc_half_widths(radius: int) -> np.ndarray:
    """Half-width of each row of the pixel disc ``dx^2 + dy^2 <= radius^2``, rows ``-radius..radius``."""
    r = int(radius)
    return np.array([math.isqrt(r * r - d * d) for d in range(-r, r + 1)], np.int32)


@njit(cache=True, nogil=True)
def _fill_discs(px: np.ndarray, py: np.ndarray, half: np.ndarray, m: np.ndarray) -> None:
    """Set each point's disc in ``m``: row ``y + d`` from ``x - half[d]`` to ``x + half[d]``, clipped."""
    h, w = m.shape
    r = (len(half) - 1) // 2
    for i in range(len(px)):
        x, y = px[i], py[i]
        for d in range(max(-r, -y), min(r, h - 1 - y) + 1):
            m[y + d, max(x - half[d + r], 0):min(x + half[d + r] + 1, w)] = 1


def coverage_mask(points: np.ndarray, shape: tuple[int, int], radius: int) -> np.ndarray:
    """uint8 mask (1 inside any feature's disc) of an image of ``shape`` (rows, cols): pixels whose
    Euclidean distance to the nearest feature (rounded to its pixel) is at most ``radius``.  Each disc
    is filled row by row in compiled code: 0.26 ms a frame on the bench frames against 1.7 ms for the
    numpy row runs / ``cv2.circle`` calls it replaced (2026-12-22, same pixels)."""
    h, w = shape[:2]
    p = np.round(np.asarray(points, float).reshape(-1, 2)).astype(np.int32)
    p = p[(p[:, 0] >= 0) & (p[:, 0] < w) & (p[:, 1] >= 0) & (p[:, 1] < h)]
    m = np.zeros((h, w), np.uint8)
    _fill_discs(np.ascontiguousarray(p[:, 0]), np.ascontiguousarray(p[:, 1]), disc_half_widths(radius), m)
    return m


def point_cover(points: np.ndarray, shape: tuple[int, int], radius: int, usable: np.ndarray | None = None) -> float:
    """Texture as % of the (usable) image covered by the features' discs."""
    m = coverage_mask(points, shape, radius)
    if usable is None:
        return 100.0 * float(np.count_nonzero(m) / m.size)
    u = usable > 0
    n = int(np.count_nonzero(u))
    return 100.0 * int(np.count_nonzero(m & u)) / n if n else 0.0


def ice_class(cover_pct: float, n_features: int, relief_sigma: float, cfg) -> str:
    """The ice type a frame's texture points to (Table 15), by Table 14's ranking: smooth ice (point
    cover below ``smooth_cover_max``) is first-year, or multi-year when its large-scale relief varies
    the brightness by more than ``smooth_multiyear_relief`` (robust sigma of the frame over the lamp pattern;
    NaN while the pattern is learnt counts as first-year); medium cover (below ``rough_cover_min``) is
    multi-year ice's cells; rough ice is platelet, or frazil from ``frazil_features`` features on."""
    if cover_pct < cfg.smooth_cover_max:
        return "multi-year" if relief_sigma > cfg.smooth_multiyear_relief else "first-year"
    if cover_pct < cfg.rough_cover_min:
        return "multi-year"
    return "frazil" if n_features >= cfg.frazil_features else "platelet"


def settled_class(times, classes, k: int, max_run: float, mid: str = "multi-year") -> str:
    """Frame ``k``'s ice class with ice-type boundaries settled: the footprint of a camera crossing from
    smooth to rough ice (first-year to platelet) is partly each for a moment, and its cover is then
    that of ``mid`` (multi-year) ice.  A run of ``mid`` frames lasting less than ``max_run`` s between
    two frames of other classes is such a crossing: its frames up to the run's middle take the class
    before it, the rest the class after (both, when they agree).  Runs not closed on both sides within
    the frames given keep their class; ``max_run`` 0 settles nothing."""
    c = classes[k]
    if c != mid or max_run <= 0:
        return c
    i = k
    while i > 0 and classes[i - 1] == mid:
        i -= 1
    j = k
    while j + 1 < len(classes) and classes[j + 1] == mid:
        j += 1
    if i == 0 or j + 1 == len(classes) or times[j] - times[i] >= max_run:
        return c
    before, after = classes[i - 1], classes[j + 1]
    return before if before == after or times[k] <= 0.5 * (times[i] + times[j]) else after
