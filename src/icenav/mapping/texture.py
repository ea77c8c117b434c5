"""Point-cover texture (dissertation section 6.2.1, Figure 61).

Each feature covers a disc of radius ``r``; texture is the share of the image inside at least one disc
(the text's union; the pseudo code's ``and`` of the two detectors' masks reads as a slip).  Many,
evenly spread features give a high value; few features, or many packed around one object, a low one.
"""

from __future__ import annotations

import cv2
import numpy as np


def coverage_mask(points: np.ndarray, shape: tuple[int, int], radius: int) -> np.ndarray:
    """uint8 mask (1 inside any feature's disc) of an image of ``shape`` (rows, cols)."""
    m = np.zeros(shape[:2], np.uint8)
    for x, y in np.round(np.asarray(points, float).reshape(-1, 2)).astype(int):
        cv2.circle(m, (int(x), int(y)), int(radius), 1, -1)
    return m


def point_cover(points: np.ndarray, shape: tuple[int, int], radius: int, usable: np.ndarray | None = None) -> float:
    """Texture as % of the (usable) image covered by the features' discs."""
    m = coverage_mask(points, shape, radius)
    if usable is None:
        return 100.0 * float(m.mean())
    u = usable > 0
    n = int(u.sum())
    return 100.0 * float(m[u].sum()) / n if n else 0.0


def texture_class(cover_pct: float, classes: dict[str, float]) -> str:
    """The first class (ordered smooth to rough) whose upper bound is above ``cover_pct``."""
    for name, upper in classes.items():
        if cover_pct < upper:
            return name
    return list(classes)[-1]
