"""The illumination pattern of the camera's own lamp, learnt from the frames, and the large-scale
brightness anomalies it reveals.

An up-looking camera at a steady altitude sees the same lamp falloff and vignetting in every frame. A
robust running mean of small copies of the frames is that pattern; a frame divided by it is flat, and
what stays brighter or darker over a large area is the ice coming nearer or going away (a deformation
hanging 0.45 m lower is about 1.5 times brighter) or a large dark patch.  Edges alone would not show a
dome on platelet ice, whose own ridges raise the local noise above its rim.
"""

from __future__ import annotations

import math

import cv2
import numpy as np

from ..core.robust import mad_sigma, median
from ..core.types import Detection
from .hue import big_components


class FlatField:
    """``update(gray)`` folds a frame into the pattern; ``ratio(gray)`` is the frame's large-scale
    brightness over the pattern, minus one, at ``1/scale`` resolution (None while warming up)."""

    def __init__(self, scale: int = 8, frames: int = 100, clip: float = 0.05, warmup: int = 10):
        self.scale, self.alpha, self.clip, self.warmup = scale, 1.0 / frames, clip, warmup
        self.flat: np.ndarray | None = None
        self.seen = 0

    def small(self, gray: np.ndarray) -> np.ndarray:
        h, w = gray.shape[:2]
        return cv2.resize(gray.astype(np.float32), (w // self.scale, h // self.scale), interpolation=cv2.INTER_AREA)

    def update(self, small: np.ndarray) -> None:
        if self.flat is None or self.flat.shape != small.shape:
            self.flat, self.seen = small.copy(), 1
            return
        self.seen += 1
        a = max(self.alpha, 1.0 / self.seen)
        d = np.clip(small - self.flat, -self.clip * self.flat, self.clip * self.flat)
        self.flat += a * d

    def ratio(self, small: np.ndarray) -> np.ndarray | None:
        if self.flat is None or self.seen < self.warmup or self.flat.shape != small.shape:
            return None
        return cv2.GaussianBlur(small, (0, 0), 1.0) / np.maximum(cv2.GaussianBlur(self.flat, (0, 0), 1.0), 1.0) - 1.0


def spread(ratio: np.ndarray, usable: np.ndarray | None = None) -> tuple[float, float]:
    """(median, robust sigma) of the flattened frame: how much the ice's own relief varies the
    brightness at large scale (multi-year domes: ~0.05; first-year: ~0.01; platelet dunes: ~0.045)."""
    v = ratio if usable is None else ratio[usable > 0]
    if v.size == 0:
        return 0.0, float("nan")
    med = median(v)
    return med, mad_sigma(v, med)


def region_candidates(ratio: np.ndarray, scale: int, cfg, usable: np.ndarray | None = None) -> list[Detection]:
    """Bright and dark regions of the flattened frame: beyond ``region_k`` robust sigmas of the frame's
    own spread and at least ``region_min`` in ratio, covering at least ``region_min_area_pct`` of it."""
    med, sig = spread(ratio, usable)
    thr = max(cfg.region_k * sig, cfg.region_min)
    out = []
    min_area = cfg.region_min_area_pct / 100.0 * ratio.size
    ok = np.ones(ratio.shape, bool) if usable is None else usable > 0
    for name, m in (("bright-region", (ratio - med > thr) & ok), ("dark-region", (med - ratio > thr) & ok)):
        m = m.astype(np.uint8)
        if cv2.countNonZero(m) < min_area:
            continue
        for c in big_components(m, math.ceil(min_area)):
            hull = (c.hull() + 0.5) * scale
            out.append(Detection("fused", (c.x * scale, c.y * scale, c.w * scale, c.h * scale),
                                 ((c.centroid[0] + 0.5) * scale, (c.centroid[1] + 0.5) * scale), float(c.area * scale * scale),
                                 hull, score=float(np.abs(ratio[c.y:c.y + c.h, c.x:c.x + c.w][c.mask > 0]).max()), evidence=(name,)))
    return out
