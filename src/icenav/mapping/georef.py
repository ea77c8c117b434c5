"""Georeferencing on the ice plane (dissertation section 6.3.2) and merging detections into mapped
anomalies.

A pixel's ray is undistorted, turned into the world by the camera pose, and met with the ice plane
``z = z_ice`` (NED: the ice is above, smaller z).  With the altitude to the ice, ``z_ice`` is the
body's depth minus its altitude.  Detections of one object in consecutive frames land on top of each
other on the ice and are merged into one mapped anomaly with a position, an extent and its frames.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from ..core.lens import CameraIntrinsics


def pixel_rays(K: CameraIntrinsics, px: np.ndarray) -> np.ndarray:
    """(N, 3) unit rays in the camera frame of distorted pixels ``px`` (N, 2)."""
    px = np.asarray(px, float).reshape(-1, 2)
    x, y = K.undistort((px[:, 0] - K.cx) / K.fx, (px[:, 1] - K.cy) / K.fy)
    r = np.column_stack([x, y, np.ones_like(x)])
    return r / np.linalg.norm(r, axis=1, keepdims=True)


def pixels_to_ice(K: CameraIntrinsics, T_world_cam: np.ndarray, px: np.ndarray, z_ice: float) -> np.ndarray:
    """(N, 3) world points where the pixels' rays meet the plane ``z = z_ice``; NaN rows for rays that
    point away from it."""
    rays = pixel_rays(K, px) @ T_world_cam[:3, :3].T
    o = T_world_cam[:3, 3]
    dz = z_ice - o[2]
    with np.errstate(divide="ignore", invalid="ignore"):
        s = dz / rays[:, 2]
    s[~(s > 0)] = np.nan
    return o + s[:, None] * rays


def world_to_pixels(K: CameraIntrinsics, T_world_cam: np.ndarray, P: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(pixels (N, 2), in-front mask (N,)) of world points ``P``."""
    R, o = T_world_cam[:3, :3], T_world_cam[:3, 3]
    Pc = (np.asarray(P, float).reshape(-1, 3) - o) @ R
    front = Pc[:, 2] > 1e-3
    px = np.full((len(Pc), 2), np.nan)
    if front.any():
        px[front] = K.project(Pc[front])
    return px, front


@dataclass
class MappedAnomaly:
    """One object on the ice, from every detection of it: world position (x north, y east), extent
    (radius, m), the frames it was seen in and the detectors/cues that saw it."""

    id: int
    position: np.ndarray
    radius: float
    frames: list[int] = field(default_factory=list)
    stamps: list[float] = field(default_factory=list)
    detectors: set = field(default_factory=set)
    weight: float = 0.0
    best: tuple[float, int, tuple] = (0.0, -1, (0, 0, 0, 0))  # (area px, frame, bbox) of the clearest view
    outline: np.ndarray = field(default_factory=lambda: np.empty((0, 2)))


class AnomalyMerger:
    """Incremental merging: a georeferenced detection joins the mapped anomaly whose extent it touches
    (within ``margin`` m) and which it would not stretch beyond ``max_radius``, else starts a new one.  Anomalies whose last sighting is more than ``window``
    frames old are final (``pop_final``) and are never touched again."""

    def __init__(self, margin: float = 0.3, window: int = 50, max_radius: float = 1.5):
        """``max_radius``: a mapped anomaly does not grow beyond this by joining (a run of false
        detections along a track would otherwise chain into one object metres long)."""
        self.margin, self.window, self.max_radius = margin, window, max_radius
        self.active: list[MappedAnomaly] = []
        self.next_id = 1

    def add(self, frame: int, t: float, centre: np.ndarray, outline: np.ndarray, area_px: float,
            bbox: tuple, detectors: set) -> MappedAnomaly:
        centre = np.asarray(centre, float)[:2]
        outline = np.asarray(outline, float)[:, :2]
        r = float(np.max(np.linalg.norm(outline - centre, axis=1))) if len(outline) else 0.0
        best, best_d = None, np.inf
        for a in self.active:
            c = float(np.linalg.norm(a.position - centre))
            d = c - a.radius - r
            if d < self.margin and d < best_d and c + r <= max(self.max_radius, a.radius):
                best, best_d = a, d
        if best is None:
            best = MappedAnomaly(self.next_id, centre.copy(), r)
            self.next_id += 1
            self.active.append(best)
        a = best
        w = max(area_px, 1.0)
        a.position = (a.position * a.weight + centre * w) / (a.weight + w)
        a.weight += w
        a.outline = _hull(np.vstack([a.outline, outline])) if len(outline) else a.outline
        a.radius = float(np.max(np.linalg.norm(a.outline - a.position, axis=1))) if len(a.outline) else max(a.radius, r)
        if not a.frames or a.frames[-1] != frame:
            a.frames.append(frame)
            a.stamps.append(t)
        a.detectors |= set(detectors)
        if area_px > a.best[0]:
            a.best = (area_px, frame, tuple(bbox))
        return a

    def pop_final(self, frame: int) -> list[MappedAnomaly]:
        done = [a for a in self.active if frame - a.frames[-1] > self.window]
        self.active = [a for a in self.active if frame - a.frames[-1] <= self.window]
        return done

    def finish(self) -> list[MappedAnomaly]:
        done, self.active = self.active, []
        return done


def _cross(a, b) -> float:
    return float(a[0] * b[1] - a[1] * b[0])


def _hull(pts: np.ndarray) -> np.ndarray:
    """Convex hull (monotone chain) of 2-D points."""
    pts = np.unique(np.round(pts, 4), axis=0)
    if len(pts) < 3:
        return pts
    pts = pts[np.lexsort((pts[:, 1], pts[:, 0]))]

    def half(seq):
        h: list = []
        for p in seq:
            while len(h) >= 2 and _cross(h[-1] - h[-2], p - h[-2]) <= 0:
                h.pop()
            h.append(p)
        return h[:-1]

    return np.array(half(pts) + half(pts[::-1]))
