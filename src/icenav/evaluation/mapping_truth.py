"""Where each truth anomaly lies in each camera frame: its polygons (local metres, on the ice plane)
projected through the truth pose, the calibration and the lens.  Numpy + OpenCV drawing, no I/O.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache

import cv2
import numpy as np

from ..core.lens import CameraIntrinsics
from ..mapping.georef import world_to_pixels


@dataclass
class TruthAnomaly:
    id: int
    kind: str
    ice_type: str
    centre: np.ndarray  # (north, east)
    radius: float
    rings: list[np.ndarray]  # each (N, 2) (north, east)


@dataclass
class TruthView:
    id: int
    area: int  # visible pixels
    bbox: tuple[int, int, int, int]
    mask: np.ndarray  # uint8 over bbox, dilated by the matching margin


def truth_anomalies(geojson: dict) -> list[TruthAnomaly]:
    out = []
    for f in geojson.get("features", []):
        g, p = f["geometry"], f["properties"]
        polys = [g["coordinates"]] if g["type"] == "Polygon" else g["coordinates"]
        rings = [np.asarray(poly[0], float)[:, ::-1] for poly in polys]  # [east, north] -> (north, east)
        out.append(TruthAnomaly(int(p["id"]), p["kind"], p.get("ice_type", ""),
                                np.array([p["center_north"], p["center_east"]], float), float(p["radius"]), rings))
    return out


class TruthProjector:
    """``views(T_world_cam)`` -> {anomaly id: TruthView} of the anomalies in a frame."""

    def __init__(self, anomalies: list[TruthAnomaly], K: CameraIntrinsics, z_ice: float,
                 usable: np.ndarray | None = None, margin_px: int = 6, reach: float = 12.0, relief=None,
                 ice_weights=None):
        """``relief(north, east)``: how far the ice hangs below ``z_ice`` there (m, + toward the vehicle),
        when known (the simulator's world); on multi-year domes 0.45 m moves an object by up to ~50 px.
        ``ice_weights(north, east)``: {ice type: (N,) weight} of the ice types blended there, when known
        (:meth:`ice_mix`)."""
        self.anoms, self.K, self.z_ice = anomalies, K, z_ice
        self.ice_weights = ice_weights
        u, v = np.meshgrid(np.linspace(0, K.width - 1, 32), np.linspace(0, K.height - 1, 24))
        u, v = u.ravel(), v.ravel()
        if usable is not None:
            keep = usable[np.round(v).astype(int), np.round(u).astype(int)] > 0
            u, v = u[keep], v[keep]
        self._mix_rays = K.pixel_rays(u, v)  # (N, 3), camera frame
        self.usable = usable
        self.margin = margin_px
        self.reach = reach
        self.centres = np.array([a.centre for a in anomalies]).reshape(-1, 2)
        self.radii = np.array([a.radius for a in anomalies])
        self.rings = {}
        for a in anomalies:
            rr = []
            for ring in a.rings:
                P = _densify(ring, 0.02)  # so straight edges stay close to the lens's curved image of them
                z = np.full(len(P), z_ice) if relief is None else z_ice + np.asarray(relief(P[:, 0], P[:, 1]), float)
                rr.append(np.column_stack([P, z]))
            self.rings[a.id] = rr

    def views(self, T_world_cam: np.ndarray) -> dict[int, TruthView]:
        H, W = self.K.height, self.K.width
        o = T_world_cam[:3, 3]
        near = np.hypot(*(self.centres - o[:2]).T) < self.reach + self.radii if len(self.centres) else []
        out = {}
        for a, is_near in zip(self.anoms, near):
            if not is_near:
                continue
            m = np.zeros((H, W), np.uint8)
            drawn = False
            for P3 in self.rings[a.id]:
                px, front = world_to_pixels(self.K, T_world_cam, P3)
                if not front.all():
                    continue
                if np.all(px[:, 0] < -W) or np.all(px[:, 0] > 2 * W) or np.all(px[:, 1] < -H) or np.all(px[:, 1] > 2 * H):
                    continue
                cv2.fillPoly(m, [np.round(np.clip(px, -4 * W, 4 * W)).astype(np.int32)], 1)
                drawn = True
            if not drawn:
                continue
            if self.usable is not None:
                m &= self.usable
            area = int(m.sum())
            if area == 0:
                continue
            x, y, w, h = cv2.boundingRect(m)
            g = self.margin
            x0, y0, x1, y1 = max(x - g, 0), max(y - g, 0), min(x + w + g, W), min(y + h + g, H)
            mm = cv2.dilate(m[y0:y1, x0:x1], np.ones((2 * g + 1, 2 * g + 1), np.uint8)) if g else m[y0:y1, x0:x1]
            out[a.id] = TruthView(a.id, area, (x0, y0, x1 - x0, y1 - y0), mm)
        return out

    def ice_mix(self, T_world_cam: np.ndarray) -> dict[str, float] | None:
        """Share of each ice type in the frame's view (blend weights averaged over a 32 x 24 grid of the
        usable pixels, projected onto the ice plane), or None when unknown or nothing is in view.  Near
        a boundary the view holds two types: the simulator's labels name only the larger share."""
        if self.ice_weights is None:
            return None
        d = self._mix_rays @ T_world_cam[:3, :3].T
        o = T_world_cam[:3, 3]
        with np.errstate(divide="ignore", invalid="ignore"):
            lam = (self.z_ice - o[2]) / d[:, 2]
        ok = np.isfinite(lam) & (lam > 0) & (lam < self.reach)
        if not ok.any():
            return None
        P = o + lam[ok, None] * d[ok]
        return {k: float(np.mean(w)) for k, w in self.ice_weights(P[:, 0], P[:, 1]).items()}


def touches(bbox: tuple[int, int, int, int], v: TruthView) -> bool:
    """Whether a detection's box covers any pixel of a truth view (with its margin)."""
    x, y, w, h = bbox
    vx, vy, vw, vh = v.bbox
    x0, y0, x1, y1 = max(x, vx), max(y, vy), min(x + w, vx + vw), min(y + h, vy + vh)
    if x0 >= x1 or y0 >= y1:
        return False
    return bool(v.mask[y0 - vy:y1 - vy, x0 - vx:x1 - vx].any())


def _densify(ring: np.ndarray, step: float) -> np.ndarray:
    out = []
    for p, q in zip(ring[:-1], ring[1:]):
        n = max(1, int(np.ceil(np.linalg.norm(q - p) / step)))
        out.append(p + (q - p) * np.linspace(0, 1, n, endpoint=False)[:, None])
    out.append(ring[-1:])
    return np.vstack(out)


def simulated_world(truth_dir):
    """The simulated dataset's world, rebuilt from ``truth/simulation.yaml`` (cached), or None."""
    from pathlib import Path

    p = Path(truth_dir) / "simulation.yaml"
    if not p.is_file():
        return None
    return _world(str(p.resolve()), p.stat().st_mtime_ns)


@lru_cache(maxsize=2)
def _world(path: str, _mtime: int):
    from ..config import SimulationConfig
    from ..io.files import read_yaml
    from ..sim.mission import build

    try:
        return build(SimulationConfig(**read_yaml(path))).world
    except Exception:  # a truth folder we cannot rebuild is scored without it
        return None


def simulated_relief(truth_dir):
    """``relief(north, east)`` of a simulated dataset's ice, or None (then scored on the flat plane)."""
    world = simulated_world(truth_dir)
    if world is None:
        return None
    return lambda n, e: world.relief_at(np.asarray(n, float), np.asarray(e, float))


def simulated_ice_weights(truth_dir):
    """``weights(north, east)`` -> {ice type: weights} of a simulated dataset's ice-type layout, or None."""
    world = simulated_world(truth_dir)
    if world is None:
        return None
    from ..sim.ice import ICE_TYPES

    def weights(n, e):
        W = world.layout.weights(np.asarray(n, float), np.asarray(e, float))
        return {k: W[..., i] for i, k in enumerate(ICE_TYPES)}

    return weights
