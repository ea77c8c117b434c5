"""Point features for mapping: Shi-Tomasi corners and SIFT blobs (SURF, which the dissertation used,
is not in OpenCV's wheels).

Texture is measured by how many features the ice yields, so a feature must mean structure, not pixel
noise: Shi-Tomasi corners are kept above an absolute minimum-eigenvalue threshold on a lightly blurred
image (OpenCV's ``qualityLevel`` is relative to the frame's strongest corner, which finds 1000
"corners" in the noise of perfectly smooth ice), and SIFT's contrast threshold is absolute already.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np


@dataclass
class MapFeatures:
    """Feature positions in pixels: ``gftt`` (N, 2) Shi-Tomasi, ``blobs`` (M, 2) SIFT."""

    gftt: np.ndarray
    blobs: np.ndarray

    @property
    def points(self) -> np.ndarray:
        return np.vstack([self.gftt, self.blobs]) if len(self.blobs) else self.gftt

    def __len__(self) -> int:
        return len(self.gftt) + len(self.blobs)


def strong_corners(gray: np.ndarray, min_eigen: float, max_count: int, min_distance: int,
                   mask: np.ndarray | None = None, block: int = 5) -> np.ndarray:
    """Shi-Tomasi corners whose minimum eigenvalue (OpenCV's normalised units) is at least ``min_eigen``,
    local maxima within ``min_distance``, strongest first, at most ``max_count``.  ``mask``: nonzero =
    usable."""
    ev = cv2.cornerMinEigenVal(gray, block, 3)
    peak = cv2.dilate(ev, np.ones((min_distance, min_distance), np.uint8))
    keep = (ev >= min_eigen) & (ev >= peak)
    if mask is not None:
        keep &= mask > 0
    ys, xs = np.nonzero(keep)
    order = np.argsort(-ev[ys, xs], kind="stable")[:max_count]
    return np.column_stack([xs[order], ys[order]]).astype(np.float32)


class FeatureExtractor:
    """``extract(gray_clahe, mask)`` -> :class:`MapFeatures`.  ``mask``: nonzero = usable pixels."""

    def __init__(self, cfg):
        self.cfg = cfg
        self.sift = cv2.SIFT_create(nfeatures=cfg.max_features, contrastThreshold=cfg.sift_contrast)

    def extract(self, gray: np.ndarray, mask: np.ndarray | None = None) -> MapFeatures:
        c = self.cfg
        g = cv2.GaussianBlur(gray, (0, 0), c.gftt_blur) if c.gftt_blur > 0 else gray
        corners = strong_corners(g, c.gftt_min_eigen, c.max_features, c.gftt_min_distance, mask)
        f = c.sift_scale
        if f > 1:
            h, w = gray.shape[:2]
            small = cv2.resize(gray, (w // f, h // f), interpolation=cv2.INTER_AREA)
            m = None if mask is None else cv2.resize(mask, (w // f, h // f), interpolation=cv2.INTER_NEAREST)
            kp = self.sift.detect(small, m)
            blobs = (np.array([k.pt for k in kp], np.float32).reshape(-1, 2) + 0.5) * f - 0.5
        else:
            kp = self.sift.detect(gray, mask)
            blobs = np.array([k.pt for k in kp], np.float32).reshape(-1, 2)
        return MapFeatures(corners, blobs)
