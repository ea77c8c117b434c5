"""The eight anomaly kinds of the dissertation's Table 8, their shapes, and where they are placed.

An anomaly is ground truth first: an id, a kind and an outline (one or more polygons in local metres,
x north, y east).  Rendering properties (albedo, relief, acoustic reflectivity) follow the kind.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

#: kind -> (albedo RGB or None for the ice's own colour, relief height m (+ hangs lower),
#:          profile ("dome" smooth, "flat" step), acoustic reflectivity multiplier, description)
KINDS: dict[str, tuple] = {
    "ice-crack": ((0.12, 0.22, 0.30), -0.01, "flat", 0.05, "crack in the ice, visual but not topographic"),
    "ice-deformation": (None, 0.45, "dome", 3.0, "topographic protrusion, ice-coloured"),
    "anemone-group": ((0.95, 0.95, 0.95), 0.04, "dome", 1.2, "white, complex shape"),
    "sea-star": ((0.92, 0.92, 0.92), 0.015, "dome", 1.1, "white, star shape"),
    "green-ice": ((0.1, 0.3, 0.1), 0.0, "flat", 1.0, "green, circular and flat"),
    "sponge": ((0.8, 0.8, 0.3), 0.08, "dome", 1.5, "yellow or purple, jagged"),
    "sea-slug": ((0.02, 0.02, 0.02), 0.02, "dome", 1.0, "black, rounded, antennae"),
    "shrimp": ((0.06, 0.05, 0.05), 0.01, "dome", 1.0, "dark, complex shape"),
}
KIND_NAMES = tuple(KINDS)
#: A purple sponge's pigment (RGB albedo, in air a crimson-magenta).  Water takes the red first
#: (``Optics.attenuation``: 0.42 /m red against 0.055 /m blue), so a purple pigment such as
#: (0.6, 0.1, 0.6) renders blue-violet at the missions' 2.5 m (OpenCV hue 111-121, deep inside the
#: blue band [82, 151]), where no hue detector can see it.  The dissertation's simulated purple sponge
#: showed "in close proximity to the blue hue band" and was found in fragments (section 6.3.3, Figure
#: 77d); this pigment gives that at 2.5 m: rendered median hue ~143, about a third of its pixels
#: outside the band (``tests/test_sim_anomalies.py``).  From 4 m on it is blue again.
SPONGE_PURPLE = (0.9, 0.02, 0.12)


@dataclass
class Anomaly:
    id: int
    kind: str
    center: tuple[float, float]
    polygons: list[np.ndarray]
    albedo: tuple[float, float, float] | None
    relief: float
    profile: str
    reflectivity: float
    ice_type: str = ""
    extra: dict = field(default_factory=dict)

    @property
    def bounds(self) -> tuple[float, float, float, float]:
        pts = np.vstack(self.polygons)
        return float(pts[:, 0].min()), float(pts[:, 0].max()), float(pts[:, 1].min()), float(pts[:, 1].max())

    @property
    def radius(self) -> float:
        pts = np.vstack(self.polygons)
        return float(np.max(np.hypot(pts[:, 0] - self.center[0], pts[:, 1] - self.center[1])))


def _circle(cx, cy, r, n=24, jitter=None):
    a = np.linspace(0, 2 * np.pi, n, endpoint=False)
    rr = r if jitter is None else r * (1 + jitter)
    return np.column_stack([cx + rr * np.cos(a), cy + rr * np.sin(a)])


def _shape(kind: str, cx: float, cy: float, rng: np.random.Generator) -> tuple[list[np.ndarray], dict]:
    rot = rng.uniform(0, 2 * np.pi)
    extra: dict = {}
    if kind == "ice-crack":
        length = rng.uniform(1.2, 2.5)
        width = rng.uniform(0.02, 0.05)
        n = 14
        s = np.linspace(-length / 2, length / 2, n)
        off = np.cumsum(rng.normal(0, 0.04, n))
        off -= np.linspace(off[0], off[-1], n)
        w = width * (0.6 + 0.4 * np.sin(np.linspace(0, np.pi, n)))
        left = np.column_stack([s, off + w / 2])
        right = np.column_stack([s, off - w / 2])[::-1]
        poly = np.vstack([left, right])
        polys = [poly]
    elif kind == "ice-deformation":
        r = rng.uniform(0.7, 1.2)
        polys = [_circle(0, 0, r, 32, 0.15 * np.sin(np.linspace(0, 6 * np.pi, 32) + rng.uniform(0, 6)))]
    elif kind == "anemone-group":
        polys = []
        for _ in range(int(rng.integers(5, 10))):
            ox, oy = rng.normal(0, 0.12, 2)
            polys.append(_circle(ox, oy, rng.uniform(0.03, 0.05), 16))
    elif kind == "sea-star":
        r_out, r_in = rng.uniform(0.07, 0.11), 0.0
        r_in = 0.4 * r_out
        a = np.linspace(0, 2 * np.pi, 10, endpoint=False)
        rr = np.where(np.arange(10) % 2 == 0, r_out, r_in)
        polys = [np.column_stack([rr * np.cos(a), rr * np.sin(a)])]
    elif kind == "green-ice":
        r = rng.uniform(0.5, 0.9)
        a = np.linspace(0, 2 * np.pi, 40, endpoint=False)
        jitter = 0.12 * np.sin(3 * a + rng.uniform(0, 6)) + 0.06 * np.sin(7 * a + rng.uniform(0, 6))
        polys = [_circle(0, 0, r, 40, jitter)]
    elif kind == "sponge":
        r = rng.uniform(0.08, 0.14)
        n = int(rng.integers(16, 24)) * 2
        a = np.linspace(0, 2 * np.pi, n, endpoint=False)
        rr = r * np.where(np.arange(n) % 2 == 0, rng.uniform(0.9, 1.3, n), rng.uniform(0.4, 0.6, n))
        polys = [np.column_stack([rr * np.cos(a), rr * np.sin(a)])]
        if rng.uniform() < 0.5:
            extra["colour"] = "purple"
        else:
            extra["colour"] = "yellow"
    elif kind == "sea-slug":
        L, W = rng.uniform(0.06, 0.09), rng.uniform(0.03, 0.04)
        a = np.linspace(0, 2 * np.pi, 20, endpoint=False)
        body = np.column_stack([L / 2 * np.cos(a), W / 2 * np.sin(a)])
        ant1 = np.array([[L / 2 - 0.005, 0.004], [L / 2 + 0.025, 0.018], [L / 2 + 0.026, 0.012], [L / 2 - 0.004, -0.001]])
        ant2 = ant1 * np.array([1, -1])
        polys = [body, ant1, ant2[::-1]]
    elif kind == "shrimp":
        L = rng.uniform(0.06, 0.09)
        s = np.linspace(-0.5, 0.5, 10)
        bend = 0.25 * L * (1 - (2 * s) ** 2)
        w = 0.012 * (1 - 0.6 * np.abs(2 * s))
        top = np.column_stack([s * L, bend + w])
        bot = np.column_stack([s * L, bend - w])[::-1]
        tail = np.array([[0.5 * L + 0.012, 0.01], [0.5 * L + 0.012, -0.008]])
        polys = [np.vstack([top, tail, bot])]
    else:  # pragma: no cover
        raise ValueError(kind)
    c, s_ = np.cos(rot), np.sin(rot)
    R = np.array([[c, -s_], [s_, c]])
    return [p @ R.T + np.array([cx, cy]) for p in polys], extra


def make_anomaly(aid: int, kind: str, cx: float, cy: float, rng: np.random.Generator) -> Anomaly:
    albedo, relief, profile, refl, _ = KINDS[kind]
    polys, extra = _shape(kind, cx, cy, rng)
    if kind == "sponge" and extra.get("colour") == "purple":
        albedo = SPONGE_PURPLE
    return Anomaly(aid, kind, (cx, cy), polys, albedo, relief, profile, refl, extra=extra)


def place_along(path_xy: np.ndarray, seed: int, count: int, lateral: float, first_id: int = 1,
                kinds: tuple[str, ...] = KIND_NAMES) -> list[Anomaly]:
    """``count`` anomalies spread evenly along a polyline (arc length), kinds cycling, each pushed
    sideways by up to ``lateral`` metres.  Deterministic in ``seed``."""
    rng = np.random.default_rng(seed)
    path_xy = np.asarray(path_xy, dtype=float)
    seg = np.linalg.norm(np.diff(path_xy, axis=0), axis=1)
    s = np.concatenate([[0.0], np.cumsum(seg)])
    total = s[-1]
    out = []
    for k in range(count):
        sk = (k + 0.5) / count * total
        x = np.interp(sk, s, path_xy[:, 0])
        y = np.interp(sk, s, path_xy[:, 1])
        i = min(int(np.searchsorted(s, sk)), len(seg))
        d = path_xy[min(i, len(path_xy) - 1)] - path_xy[max(i - 1, 0)]
        n = np.array([-d[1], d[0]]) / (np.linalg.norm(d) + 1e-12)
        off = rng.uniform(-lateral, lateral)
        kind = kinds[k % len(kinds)]
        out.append(make_anomaly(first_id + k, kind, x + off * n[0], y + off * n[1], rng))
    return out


def place_ring(cx: float, cy: float, radius: float, seed: int, count: int, first_id: int = 1,
               kinds: tuple[str, ...] = KIND_NAMES) -> list[Anomaly]:
    """``count`` anomalies on a ring (for in-place rotations, where there is no path to follow)."""
    rng = np.random.default_rng(seed)
    out = []
    for k in range(count):
        a = 2 * np.pi * (k + 0.5) / count
        kind = kinds[k % len(kinds)]
        out.append(make_anomaly(first_id + k, kind, cx + radius * np.cos(a), cy + radius * np.sin(a), rng))
    return out
