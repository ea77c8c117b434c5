"""Vehicle trajectories under the ice (dissertation Tables 9-10, plus a lawnmower survey) and events.

A trajectory is generated densely (100 Hz) as position (NED) and ZYX Euler attitude, then
interpolated at any sensor timestamp.  Translation paths are followed at constant speed; yaw follows
the path tangent where the dissertation couples them (s-curve, lawnmower turns) and is held constant
where it decouples them (surge, rectangle).

Events modify a stretch of any trajectory: ``ice-out-of-view`` (the vehicle descends beyond the lamp's
reach and the sonar window, or pitches away: the main cause of error in the dissertation's real
dives), ``camera-dropout`` (black frames) and ``sonar-no-returns``.  Attitude and depth changes are
ramped in and out smoothly over ``ramp`` seconds.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from ..core.errors import ConfigError
from ..core.geometry import euler_zyx_to_matrix

KINDS = ("surge", "yaw", "rectangle", "scurve", "lawnmower")
EVENT_KINDS = ("ice-out-of-view", "camera-dropout", "sonar-no-returns")
DT = 0.01


@dataclass
class Event:
    kind: str
    start: float  # s from the start of the mission
    duration: float  # s
    mode: str = "descend"  # ice-out-of-view: "descend" or "pitch"
    depth: float = 16.0  # m added to the depth when descending
    pitch: float = np.radians(-35.0)  # rad added when pitching away (nose down)
    ramp: float = 8.0  # s

    def __post_init__(self):
        if self.kind not in EVENT_KINDS:
            raise ConfigError(f"event kind {self.kind!r}: expected one of {', '.join(EVENT_KINDS)}")
        if self.duration <= 0 or self.start < 0:
            raise ConfigError(f"event {self.kind}: start must be >= 0 and duration > 0")
        if self.mode not in ("descend", "pitch"):
            raise ConfigError(f"event {self.kind}: mode must be 'descend' or 'pitch'")

    def active(self, t: np.ndarray) -> np.ndarray:
        return (t >= self.start) & (t < self.start + self.duration)

    def weight(self, t: np.ndarray) -> np.ndarray:
        """0..1 smooth envelope: ramps up over ``ramp`` s from ``start``, down before the end."""
        r = max(min(self.ramp, self.duration / 2), 1e-6)
        up = np.clip((t - self.start) / r, 0, 1)
        down = np.clip((self.start + self.duration - t) / r, 0, 1)
        w = np.minimum(up, down)
        return w * w * (3 - 2 * w)


@dataclass
class TrajectoryParams:
    kind: str = "surge"
    distance: float = 600.0  # m (translation trajectories)
    angle: float = 360.0  # deg (yaw-only)
    speed: float = 0.5  # m/s
    yaw_rate: float = 5.0  # deg/s (yaw-only)
    altitude: float = 2.5  # m below the ice datum
    radius: float = 30.0  # m (s-curve semicircles)
    leg: float = 50.0  # m (lawnmower)
    spacing: float = 4.0  # m (lawnmower line spacing)
    roll_pitch_amplitude: float = 0.0  # deg, small oscillation of roll and pitch
    roll_pitch_period: float = 9.0  # s
    current: tuple[float, float] = (0.0, 0.0)  # m/s world-frame drift (north, east)
    heading: float = 0.0  # deg, initial yaw
    events: list[Event] = field(default_factory=list)

    def validate(self) -> None:
        if self.kind not in KINDS:
            raise ConfigError(f"trajectory kind {self.kind!r}: expected one of {', '.join(KINDS)}")
        for name in ("distance", "angle", "speed", "yaw_rate", "altitude", "radius", "leg", "spacing", "roll_pitch_period"):
            v = getattr(self, name)
            if not np.isfinite(v) or v <= 0:
                raise ConfigError(f"trajectory.{name} must be a positive number, got {v}")


@dataclass
class DenseTrajectory:
    t: np.ndarray
    xyz: np.ndarray  # (N, 3) NED
    ypr: np.ndarray  # (N, 3) yaw, pitch, roll (yaw unwrapped)
    events: list[Event]

    @property
    def duration(self) -> float:
        return float(self.t[-1])

    def sample(self, times: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Positions (N, 3) and attitudes (N, 3) at ``times`` (linear interpolation)."""
        times = np.asarray(times, dtype=float)
        xyz = np.column_stack([np.interp(times, self.t, self.xyz[:, k]) for k in range(3)])
        ypr = np.column_stack([np.interp(times, self.t, self.ypr[:, k]) for k in range(3)])
        return xyz, ypr

    def poses(self, times: np.ndarray) -> np.ndarray:
        """(N, 4, 4) ``T_world_body`` at ``times``."""
        xyz, ypr = self.sample(times)
        T = np.repeat(np.eye(4)[None], len(xyz), axis=0)
        for i in range(len(xyz)):
            T[i, :3, :3] = euler_zyx_to_matrix(*ypr[i])
            T[i, :3, 3] = xyz[i]
        return T

    def flags(self, kind: str, times: np.ndarray) -> np.ndarray:
        """Boolean per time: inside an event of this kind."""
        out = np.zeros(len(np.atleast_1d(times)), bool)
        for e in self.events:
            if e.kind == kind:
                out |= e.active(np.atleast_1d(times))
        return out

    def path_xy(self) -> np.ndarray:
        return self.xyz[:, :2]


def _path(p: TrajectoryParams) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(t, xy, yaw) of the nominal path before attitude oscillation, current and events."""
    v = p.speed
    if p.kind == "yaw":
        w = np.radians(p.yaw_rate)
        T = np.radians(p.angle) / w
        t = np.arange(0.0, T + DT / 2, DT)
        return t, np.zeros((len(t), 2)), w * t
    T = p.distance / v
    t = np.arange(0.0, T + DT / 2, DT)
    s = v * t  # arc length
    if p.kind == "surge":
        return t, np.column_stack([s, np.zeros_like(s)]), np.zeros_like(s)
    if p.kind == "rectangle":
        # 200 sway / 100 surge / 200 / 100 for 600 m: legs in the ratio 2:1:2:1, constant heading
        legs = np.array([2.0, 1.0, 2.0, 1.0]) * p.distance / 6.0
        dirs = np.array([[0.0, 1.0], [1.0, 0.0], [0.0, -1.0], [-1.0, 0.0]])
        ends = np.cumsum(legs)
        xy = np.zeros((len(s), 2))
        start = np.zeros(2)
        prev = 0.0
        for L, d, e in zip(legs, dirs, ends):
            sel = (s >= prev) & (s <= e + 1e-9)
            xy[sel] = start + np.outer(s[sel] - prev, d)
            start = start + L * d
            prev = e
        return t, xy, np.zeros_like(s)
    if p.kind == "scurve":
        # alternating semicircles of radius R: right turn, left turn, ... (377 m = 4 semicircles of 30 m)
        R = p.radius
        half = np.pi * R
        k = np.floor(s / half).astype(int)
        u = s - k * half
        sign = np.where(k % 2 == 0, 1.0, -1.0)  # +1 turning to starboard (yaw increasing)
        # each semicircle starts heading north (k even) or south (k odd) and advances 2R east
        ang = u / R
        heading0 = np.where(k % 2 == 0, 0.0, np.pi)
        yaw = heading0 + sign * ang
        # centre of the k-th semicircle: k*2R + R east of the start
        cy = 2 * R * k + R
        x = np.where(k % 2 == 0, R * np.sin(ang), -R * np.sin(ang))
        y = cy - R * np.cos(ang)
        yaw = np.unwrap(yaw)
        return t, np.column_stack([x, y]), yaw
    if p.kind == "lawnmower":
        L, d = p.leg, p.spacing
        r = d / 2
        turn = np.pi * r
        period = L + turn
        k = np.floor(s / period).astype(int)
        u = s - k * period
        on_leg = u < L
        north = k % 2 == 0
        x = np.where(on_leg, np.where(north, u, L - u), 0.0)
        y = k * d + np.zeros_like(u)
        yaw = np.where(north, 0.0, np.pi)
        a = (u - L) / r  # turn angle
        tx = np.where(north, L + r * np.sin(a), -r * np.sin(a))
        ty = k * d + r - r * np.cos(a)
        tyaw = np.where(north, a, np.pi - a)
        x = np.where(on_leg, x, tx)
        y = np.where(on_leg, y, ty)
        yaw = np.unwrap(np.where(on_leg, yaw, tyaw))
        return t, np.column_stack([x, y]), yaw
    raise ConfigError(f"unknown trajectory kind {p.kind!r}")  # pragma: no cover


def generate(p: TrajectoryParams, ice_draft: float) -> DenseTrajectory:
    p.validate()
    t, xy, yaw = _path(p)
    yaw = yaw + np.radians(p.heading)
    if p.heading:
        c, s = np.cos(np.radians(p.heading)), np.sin(np.radians(p.heading))
        xy = xy @ np.array([[c, s], [-s, c]])
    xy = xy + np.outer(t, np.asarray(p.current, dtype=float))
    z = np.full_like(t, ice_draft + p.altitude)
    A = np.radians(p.roll_pitch_amplitude)
    roll = A * np.sin(2 * np.pi * t / p.roll_pitch_period)
    pitch = A * np.sin(2 * np.pi * t / (1.37 * p.roll_pitch_period) + 0.8)
    for e in p.events:
        if e.kind != "ice-out-of-view":
            continue
        w = e.weight(t)
        if e.mode == "descend":
            z = z + e.depth * w
        else:
            pitch = pitch + e.pitch * w
    return DenseTrajectory(t, np.column_stack([xy, z]), np.column_stack([yaw, pitch, roll]), list(p.events))


def sensor_times(duration: float, rate: float, offset: float, jitter: float, rng: np.random.Generator) -> np.ndarray:
    """Timestamps of a free-running sensor: ``offset + k / rate`` plus Gaussian jitter (s), strictly
    increasing and inside [0, duration]."""
    if rate <= 0:
        raise ConfigError(f"sensor rate must be positive, got {rate}")
    n = int(np.floor((duration - offset) * rate)) + 1
    if n < 2:
        raise ConfigError(f"mission of {duration:.1f} s gives fewer than two frames at {rate} Hz")
    t = offset + np.arange(n) / rate
    if jitter > 0:
        t = t + np.clip(rng.normal(0.0, jitter, n), -0.4 / rate, 0.4 / rate)
    t = np.clip(t, 0.0, duration)
    return np.maximum.accumulate(t + np.arange(n) * 1e-9)
