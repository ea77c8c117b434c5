"""Hue mapping and the two hue anomaly detectors (dissertation sections 6.2.3-6.2.4, Figures 64, 67, 68).

Hue is OpenCV's 0-179 scale.  Under-ice images are mostly the blues of ice and water, the band
``[T_BL, T_BH]``; what lies outside is candidate anomaly colour.  Hues 0 and 179 are where OpenCV puts
greys, whites and blacks, which the local-maximum detector skips (and so misses white and black
animals; the fused detector looks at brightness for those).
"""

from __future__ import annotations

import math
from typing import NamedTuple

import cv2
import numpy as np

from ..core.types import Detection

_KERNEL = np.ones((3, 3), np.uint8)


def outside_band(hue: np.ndarray, low: int, high: int) -> np.ndarray:
    """uint8 mask (1) of pixels whose hue is outside the blue band [low, high]."""
    inside = cv2.inRange(np.ascontiguousarray(hue), int(low), int(high))
    return cv2.threshold(inside, 0, 1, cv2.THRESH_BINARY_INV)[1]


def non_blue_percent(hue: np.ndarray, low: int, high: int, usable: np.ndarray | None = None,
                     outside: np.ndarray | None = None) -> float:
    """Figure 64: % of the (usable) pixels whose hue is outside the blue band (``outside``: that mask,
    when already computed)."""
    nb = (outside_band(hue, low, high) if outside is None else outside).astype(np.uint8, copy=False)
    if usable is None:
        return 100.0 * cv2.countNonZero(nb) / nb.size
    u = (usable > 0).astype(np.uint8)
    n = cv2.countNonZero(u)
    return 100.0 * cv2.countNonZero(nb & u) / n if n else 0.0


def close(mask: np.ndarray, times: int) -> np.ndarray:
    """Dilate ``times`` then erode ``times`` (3x3), as Figures 67-68 do."""
    m = mask.astype(np.uint8)
    if times > 0:
        m = cv2.erode(cv2.dilate(m, _KERNEL, iterations=times), _KERNEL, iterations=times)
    return m


class Component(NamedTuple):
    x: int
    y: int
    w: int
    h: int
    area: int
    centroid: tuple[float, float]
    #: uint8 mask (1) of the component over its bounding box
    mask: np.ndarray

    def hull(self) -> np.ndarray:
        """(M, 2) convex hull of the component's outer border, frame pixels."""
        cs, _ = cv2.findContours(self.mask, cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_SIMPLE)
        return cv2.convexHull(np.vstack(cs)).reshape(-1, 2).astype(float) + [self.x, self.y]


def big_components(mask: np.ndarray, min_area: int) -> list[Component]:
    """The 8-connected components of a uint8 mask with at least ``min_area`` pixels, in the order
    OpenCV's BBDT labelling numbers them (its 2x2 blocks in raster order).  The masks here are sparse
    (a hundred pixels of a frame, scattered): each component is found by its outer border
    (``findContours``, whose 1-pixel borders are 8-connected), those whose bounding box is too small to
    hold ``min_area`` pixels are dropped unlabelled, and the rest are labelled in their box alone.  The
    same components, areas and masks as labelling the whole frame (tested against it), a third of its
    cost on a frame's closed non-blue mask."""
    cs, hier = cv2.findContours(mask, cv2.RETR_CCOMP, cv2.CHAIN_APPROX_SIMPLE)
    if hier is None:
        return []
    out = []
    for c, link in zip(cs, hier[0]):
        if link[3] != -1:  # the border of a hole (RETR_CCOMP puts every component's outer border on top)
            continue
        x, y, w, h = cv2.boundingRect(c)
        if w * h < min_area:
            continue
        _, lab, stats, cents = cv2.connectedComponentsWithStatsWithAlgorithm(mask[y:y + h, x:x + w], 8, cv2.CV_32S, cv2.CCL_BBDT)
        px, py = (int(v) for v in c[0, 0])  # the border starts at the component's first pixel
        j = lab[py - y, px - x]
        area = int(stats[j, cv2.CC_STAT_AREA])
        if area < min_area:
            continue
        comp = (lab == j).astype(np.uint8)
        by = y // 2  # BBDT's order: the first 2x2 block holding a pixel of the component
        xs = np.flatnonzero(comp[max(0, 2 * by - y):2 * by + 2 - y].any(0))
        out.append(((by, (int(xs[0]) + x) // 2), Component(x, y, w, h, area, (float(cents[j][0] + x), float(cents[j][1] + y)), comp)))
    out.sort(key=lambda t: t[0])
    return [t[1] for t in out]


def components(mask: np.ndarray, min_area: float, detector: str, evidence: tuple[str, ...] = ()) -> list[Detection]:
    """Connected components (8-connected) of ``mask`` with more than ``min_area`` pixels."""
    mask = mask.astype(np.uint8)
    if cv2.countNonZero(mask) <= min_area:
        return []
    out = []
    for k in big_components(mask, math.floor(min_area) + 1):
        out.append(Detection(detector, (k.x, k.y, k.w, k.h), k.centroid, float(k.area), k.hull(),
                             evidence=evidence or (detector,)))
    return out


def hue_histogram(hue: np.ndarray, usable: np.ndarray | None = None) -> np.ndarray:
    """Pixel count of each hue 0-179 (over the usable pixels)."""
    mask = None if usable is None else (usable > 0).astype(np.uint8)
    h = cv2.calcHist([np.ascontiguousarray(hue)], [0], mask, [180], [0, 180])  # exact counts, ~8x bincount's speed
    return h.ravel().astype(np.int64)


def local_max_hues(hist: np.ndarray, low: int, high: int, share_low: float, share_high: float) -> list[int]:
    """Figure 67's candidate hues: local maxima of the histogram outside the blue band and off 0 and
    179, holding between ``share_low`` and ``share_high`` of the pixels."""
    h = np.asarray(hist, np.int64)
    total = max(int(h.sum()), 1)
    i = np.arange(1, 179)
    c = h[1:179]
    share = c / total
    keep = ((i < low) | (i > high)) & (share >= share_low) & (share <= share_high) & (c > h[:178]) & (c > h[2:180])
    return [int(v) for v in i[keep]]


def local_max_detections(hue: np.ndarray, cfg, usable: np.ndarray | None = None) -> list[Detection]:
    """Figure 67: pixels of each candidate hue and its two neighbours, closed, components > T_A."""
    hues = local_max_hues(hue_histogram(hue, usable), cfg.blue_low, cfg.blue_high, cfg.hist_low, cfg.hist_high)
    if not hues:
        return []
    lut = np.zeros(256, np.uint8)
    for i in hues:
        lut[max(i - 1, 0):i + 2] = 1
    mask = lut[hue]
    if usable is not None:
        mask &= (usable > 0).astype(np.uint8)
    return components(close(mask, cfg.morphology), min_area_px(hue.shape, cfg), "local-max")


def blue_threshold_detections(hue: np.ndarray, cfg, usable: np.ndarray | None = None,
                              outside: np.ndarray | None = None) -> list[Detection]:
    """Figure 68: every pixel outside the blue band, closed, components > T_A."""
    mask = (outside_band(hue, cfg.blue_low, cfg.blue_high) if outside is None else outside).astype(np.uint8)
    if usable is not None:
        mask &= (usable > 0).astype(np.uint8)
    return components(close(mask, cfg.morphology), min_area_px(hue.shape, cfg), "blue-threshold")


def min_area_px(shape, cfg) -> float:
    return cfg.min_area_pct / 100.0 * shape[0] * shape[1]
