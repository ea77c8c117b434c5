"""Forward-looking sonar geometry: explicit range and bearing tables, polar <-> Cartesian.

Polar images: rows = range bins (row 0 nearest), columns = beams (column 0 port-most).  Ranges and
bearings are explicit arrays because real sensors have non-uniform bearing tables; Cartesian fans
are made by backward mapping only (each output pixel looks up its range and bearing).

Sonar frame: x along the boresight, y to starboard; bearing is positive to starboard, elevation
positive up toward the ice (the boresight is tilted up by ``tilt`` from the body x axis).

The simulator renders through this module, so it is part of the simulator's fingerprint
(``icenav.sim.provenance``): any change to its code makes every cached dataset stale.  Odometry-only
geometry belongs in ``sonar.odometry`` (2026-12-25: a helper added here re-simulated a benchmark's data).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import cv2
import numpy as np

from ..core.geometry import pose_body_sensor, rotation_body_sonar


def sine_spaced_bearings(n_beams: int, fov: float) -> np.ndarray:
    """Bearings equally spaced in sin(bearing), as a linear array's beamformer steers them
    (denser toward the edges in angle): a realistic non-uniform table."""
    s = np.linspace(-np.sin(fov / 2), np.sin(fov / 2), n_beams)
    return np.arcsin(s)


def _table_index(v, table: np.ndarray) -> np.ndarray:
    """Fractional index of values in an increasing table, -1 outside it (with a round-off margin)."""
    v = np.asarray(v, dtype=float)
    eps = 1e-9 * max(1.0, float(np.abs(table).max()))
    idx = np.interp(np.clip(v, table[0], table[-1]), table, np.arange(len(table), dtype=float))
    return np.where((v < table[0] - eps) | (v > table[-1] + eps), -1.0, idx)


@dataclass
class SonarGeometry:
    ranges: np.ndarray  # (n_bins,) slant range of each bin centre, m, increasing
    bearings: np.ndarray  # (n_beams,) rad, increasing (port negative)
    elevation_aperture: float = np.radians(20.0)  # full vertical beam width, rad
    tilt: float = np.radians(30.0)  # boresight above the body x axis, rad
    position: tuple[float, float, float] = (0.6, 0.0, -0.15)  # lever arm in the body frame, m
    sound_speed: float = 1440.0
    frequency: float = 900e3
    beam_width: float = np.radians(1.0)  # horizontal one-way -3 dB width, rad
    extra: dict = field(default_factory=dict)

    def __post_init__(self):
        self.ranges = np.asarray(self.ranges, dtype=np.float64).reshape(-1)
        self.bearings = np.asarray(self.bearings, dtype=np.float64).reshape(-1)

    @classmethod
    def blueview_p900_45(cls, **kw) -> "SonarGeometry":
        """BlueView P900-45-like defaults: 45 deg, 256 beams, 20 deg elevation, 2.54 cm bins, 1-20 m."""
        n_beams = kw.pop("n_beams", 256)
        fov = kw.pop("fov", np.radians(45.0))
        r_min, r_max, dr = kw.pop("range_min", 1.0), kw.pop("range_max", 20.0), kw.pop("range_resolution", 0.0254)
        n_bins = int(round((r_max - r_min) / dr))
        ranges = r_min + (np.arange(n_bins) + 0.5) * dr
        return cls(ranges=ranges, bearings=sine_spaced_bearings(n_beams, fov), **kw)

    @property
    def n_bins(self) -> int:
        return len(self.ranges)

    @property
    def n_beams(self) -> int:
        return len(self.bearings)

    @property
    def range_resolution(self) -> float:
        return float(np.median(np.diff(self.ranges))) if self.n_bins > 1 else 0.0

    @property
    def fov(self) -> float:
        return float(self.bearings[-1] - self.bearings[0])

    @property
    def R_body_sonar(self) -> np.ndarray:
        return rotation_body_sonar(self.tilt)

    @property
    def T_body_sensor(self) -> np.ndarray:
        return pose_body_sensor(self.R_body_sonar, self.position)

    # --- table lookups --------------------------------------------------------------------------
    def bin_of_range(self, r) -> np.ndarray:
        """Fractional row index of slant range(s) (interpolated in the range table; -1 outside it)."""
        return _table_index(r, self.ranges)

    def beam_of_bearing(self, b) -> np.ndarray:
        """Fractional column index of bearing(s) (interpolated in the non-uniform bearing table; -1
        outside it)."""
        return _table_index(b, self.bearings)

    # --- Cartesian fan ----------------------------------------------------------------------------
    def fan_maps(self, resolution: float | None = None, width: int | None = None) -> tuple[np.ndarray, np.ndarray, float]:
        """Backward maps (map_col, map_row) from a Cartesian fan image to the polar image, and the
        fan's pixel size (m).  Fan image: apex at the bottom centre, boresight up, starboard right."""
        r_max = float(self.ranges[-1])
        half = max(abs(self.bearings[0]), abs(self.bearings[-1]))
        if resolution is None:
            width = width or 2 * int(np.ceil(r_max * np.sin(half) / max(self.range_resolution, 1e-3)))
            resolution = 2 * r_max * np.sin(half) / width
        W = int(np.ceil(2 * r_max * np.sin(half) / resolution))
        H = int(np.ceil(r_max / resolution))
        v, u = np.mgrid[0:H, 0:W].astype(np.float64)
        y = (u + 0.5 - W / 2) * resolution  # starboard
        x = (H - v - 0.5) * resolution  # forward along the boresight
        r = np.hypot(x, y)
        b = np.arctan2(y, x)
        rows = self.bin_of_range(r).astype(np.float32)
        cols = self.beam_of_bearing(b).astype(np.float32)
        return cols, rows, float(resolution)

    def to_fan(self, polar: np.ndarray, resolution: float | None = None, maps=None) -> np.ndarray:
        """Cartesian fan view of a polar image (outside the fan: 0)."""
        cols, rows, _ = maps if maps is not None else self.fan_maps(resolution)
        return cv2.remap(polar, cols, rows, cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT, borderValue=0)

    # --- sonar.yaml -----------------------------------------------------------------------------
    def to_dict(self) -> dict:
        return {
            "n_bins": self.n_bins,
            "n_beams": self.n_beams,
            "ranges": [round(float(r), 6) for r in self.ranges],
            "bearings": [round(float(b), 9) for b in self.bearings],
            "range_resolution": round(self.range_resolution, 6),
            "elevation_aperture": float(self.elevation_aperture),
            "beam_width": float(self.beam_width),
            "tilt": float(self.tilt),
            "T_body_sensor": [[float(v) for v in row] for row in self.T_body_sensor],
            "sound_speed": float(self.sound_speed),
            "frequency": float(self.frequency),
            **self.extra,
        }

    @classmethod
    def from_dict(cls, d: dict) -> "SonarGeometry":
        T = np.asarray(d.get("T_body_sensor", np.eye(4)), dtype=float).reshape(4, 4)
        known = {"n_bins", "n_beams", "ranges", "bearings", "range_resolution", "elevation_aperture", "beam_width",
                 "tilt", "T_body_sensor", "sound_speed", "frequency"}
        return cls(
            ranges=np.asarray(d["ranges"], float),
            bearings=np.asarray(d["bearings"], float),
            elevation_aperture=float(d.get("elevation_aperture", np.radians(20))),
            tilt=float(d.get("tilt", 0.0)),
            position=tuple(T[:3, 3]),
            sound_speed=float(d.get("sound_speed", 1440.0)),
            frequency=float(d.get("frequency", 900e3)),
            beam_width=float(d.get("beam_width", np.radians(1.0))),
            extra={k: v for k, v in d.items() if k not in known},
        )


def flat_ice_elevation(axis_z, up_z, height, r):
    """Elevation angle(s) at which a beam reaches flat ice, and whether it does.

    The beam's direction at elevation e is ``d(e) = cos e * a + sin e * u`` (``a`` its elevation-0 axis,
    ``u`` the sonar's up axis, both in the world); the ice is ``height`` away along world z (< 0 when
    above).  Solves ``r * d_z(e) = height``, i.e. ``A cos e + B sin e = height / r``, keeping the root
    nearest the boresight.  Broadcasts over ``axis_z`` (beams) and ``r`` (ranges).
    """
    A, B = np.asarray(axis_z), np.asarray(up_z)
    Rm = np.sqrt(A * A + B * B)
    base = np.arctan2(B, A)
    ratio = height / np.asarray(r) / Rm
    acs = np.arccos(np.clip(ratio, -1, 1))
    e1 = (base + acs + np.pi) % (2 * np.pi) - np.pi
    e2 = (base - acs + np.pi) % (2 * np.pi) - np.pi
    return np.where(np.abs(e1) <= np.abs(e2), e1, e2), np.abs(ratio) < 1


def flat_ice_points(g: SonarGeometry, T_world_sonar: np.ndarray, ice_z: float) -> np.ndarray:
    """World points (n_bins, n_beams, 3) of flat ice at depth ``ice_z`` seen in each polar cell
    (NaN where the cell's range does not reach the ice inside the elevation aperture).

    The elevation e of a cell follows from ``o_z + r d_z(e) = ice_z`` with
    ``d(e) = cos e (cos b x_s + sin b y_s) + sin e up_s``.
    """
    R, o = T_world_sonar[:3, :3], T_world_sonar[:3, 3]
    up = -R[:, 2]
    a = np.einsum("k,j->kj", R[:, 0], np.cos(g.bearings)) + np.einsum("k,j->kj", R[:, 1], np.sin(g.bearings))
    r = g.ranges[:, None]
    e, ok = flat_ice_elevation(a[2][None, :], up[2], ice_z - o[2], r)
    ok &= np.abs(e) <= g.elevation_aperture / 2
    d = np.cos(e)[..., None] * a.T[None, :, :] + np.sin(e)[..., None] * up[None, None, :]
    P = o[None, None, :] + r[..., None] * d
    P[~ok] = np.nan
    return P


def project_to_polar(g: SonarGeometry, T_world_sonar: np.ndarray, P: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Fractional (row, col) of world points in the polar image (-1 outside the tables); the
    bearing of a point is ``atan2(y_s, x_s)``, its row follows its slant range."""
    q = (np.asarray(P) - T_world_sonar[:3, 3]) @ T_world_sonar[:3, :3]
    r = np.linalg.norm(q, axis=-1)
    b = np.arctan2(q[..., 1], q[..., 0])
    return g.bin_of_range(r), g.beam_of_bearing(b)


class GroundRays:
    """The beams through fractional polar points, ready to be cut by flat ice at any altitude: the
    table lookups and the beam axes (which depend on the points and the attitude only) are made once,
    and :meth:`on_ice` projects them for each altitude a fit tries."""

    __slots__ = ("r", "a", "up", "aperture")

    def __init__(self, r: np.ndarray, a: np.ndarray, up: np.ndarray, aperture: float):
        # slant ranges (n,), elevation-0 beam axes (3, n) and the sonar's up (3,) in the level frame,
        # the elevation aperture (rad)
        self.r, self.a, self.up, self.aperture = r, a, up, aperture

    def __getitem__(self, idx) -> "GroundRays":
        """The rays of a subset of the points (a mask or indices)."""
        return GroundRays(self.r[idx], self.a[:, idx], self.up, self.aperture)

    def on_ice(self, altitude, altitude_gradient: bool = False):
        """:func:`polar_to_ground` of these rays at ``altitude`` (a scalar or one per point)."""
        r, a, up = self.r, self.a, self.up
        e, ok = flat_ice_elevation(a[2], up[2], -altitude, r)
        ok &= np.abs(e) <= self.aperture  # the pattern's side lobes still see some ice
        ce, se = np.cos(e), np.sin(e)
        x = r * (ce * a[0] + se * up[0])
        y = r * (ce * a[1] + se * up[1])
        if not altitude_gradient:
            return np.column_stack([x, y]), ok
        dz_de = r * (up[2] * ce - a[2] * se)
        de = -1.0 / np.where(np.abs(dz_de) > 1e-9, dz_de, 1e-9)
        gx = r * (up[0] * ce - a[0] * se) * de
        gy = r * (up[1] * ce - a[1] * se) * de
        return np.column_stack([x, y]), ok, np.column_stack([gx, gy])


def ground_rays(g: SonarGeometry, rows, cols, roll: float = 0.0, pitch: float = 0.0) -> GroundRays:
    """The :class:`GroundRays` of fractional polar coordinates, the sonar at ``roll`` and ``pitch``."""
    from ..core.geometry import euler_zyx_to_matrix

    r = np.interp(rows, np.arange(g.n_bins), g.ranges)
    b = np.interp(cols, np.arange(g.n_beams), g.bearings)
    R = euler_zyx_to_matrix(0.0, pitch, roll) @ g.R_body_sonar
    return GroundRays(r, np.outer(R[:, 0], np.cos(b)) + np.outer(R[:, 1], np.sin(b)), -R[:, 2], g.elevation_aperture)


def polar_to_ground(g: SonarGeometry, rows, cols, altitude: float, roll: float = 0.0, pitch: float = 0.0,
                    altitude_gradient: bool = False):
    """Ground-plane points (n, 2) seen at fractional polar coordinates, in the sonar's *level* frame
    (x forward horizontally, y starboard, origin below the sonar), for flat ice ``altitude`` metres
    above the sonar: this is where foreshortening is removed.  Also returns a validity mask (the
    range reaches the ice inside the elevation aperture), and with ``altitude_gradient`` the (n, 2)
    derivative of the points with respect to the altitude (how far ice off the plane is misplaced:
    from ``r d_z(e) = -altitude``, ``de/d altitude = -1 / (r d_z'(e))``).  A fit that projects the
    same points at several altitudes makes their :func:`ground_rays` once instead."""
    return ground_rays(g, rows, cols, roll, pitch).on_ice(altitude, altitude_gradient)


def near_edge_height(img: np.ndarray, g: SonarGeometry, start_range: float = 2.5, edge_beams: int = 20,
                     min_beams: int = 16) -> float | None:
    """Height of the ice above the sonar (m) from where its returns begin, or None when too few beams
    show an edge.  Nearer than the upper edge of the vertical beam meets the ice there is water; each
    beam's profile (blurred, 3 px along range, 1 across) first reaches half its maximum beyond
    ``start_range`` (past the near-field ringing) at slant range ``r``, and the ice is ``r d_z`` above,
    ``d_z`` the upward component of that beam's direction at elevation +aperture / 2 (the -3 dB edge
    of a two-way pattern of that aperture); the median over the beams.  It sees the ice a few metres
    out, not the spot straight above that an altimeter reads.  On the simulator's level ice it reads
    ~0.08 m short (the half-maximum lies inside the pattern's edge; per frame sd 0.011 m).
    ``edge_beams`` at each border of the fan are left out (the sonar's side lobes and the fan's edge);
    ``start_range`` must lie past the near-field ringing (the simulator's ends at 1.6 m) and before
    the edge (a sonar nearer the ice than ~1.6 m gets None, and the caller keeps its altitude)."""
    lo = int(np.searchsorted(g.ranges, start_range))
    cols = np.arange(edge_beams, g.n_beams - edge_beams)
    if img is None or img.ndim != 2 or lo >= g.n_bins - 2 or len(cols) < min_beams:
        return None
    prof = cv2.GaussianBlur(np.ascontiguousarray(img, np.float32), (0, 0), sigmaX=1.0, sigmaY=3.0)[lo:, cols]
    peak = prof.max(axis=0)
    k = np.argmax(prof > 0.5 * peak, axis=0)
    ok = (peak > 0) & (k > 0)
    if ok.sum() < min_beams:
        return None
    c = np.flatnonzero(ok)
    k = k[c]
    p1, p0 = prof[k, c], prof[k - 1, c]
    frac = np.clip((0.5 * peak[c] - p0) / np.maximum(p1 - p0, 1e-6), 0.0, 1.0)
    rays = ground_rays(g, lo + k - 1 + frac, cols[c])
    e = g.elevation_aperture / 2
    up = -(np.cos(e) * rays.a[2] + np.sin(e) * rays.up[2])  # body z is down
    return float(np.median(rays.r * up))


def horizontal_range(slant_range, altitude: float):
    """Horizontal distance on the ice plane of a return at ``slant_range``, for a sonar ``altitude``
    metres below flat ice (the elevation of the return is fixed by the geometry, not by the tilt)."""
    r = np.asarray(slant_range, dtype=float)
    return np.sqrt(np.maximum(r * r - altitude * altitude, 0.0))
