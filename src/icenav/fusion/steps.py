"""From two unsynchronised ``Motion`` streams to graph steps between consecutive nodes (Figure 100).

Nodes are the camera's frame stamps (the faster sensor sets the node rate, section 8.3).  Where the
camera has no frames for longer than ``gap`` seconds, nodes fall on the sonar's stamps instead, so a
blind camera never leaves the graph without nodes.  Each step ``[t0, t1]`` gets

- the sonar's x, y, yaw over exactly that interval: the velocity of every sonar pair that overlaps it
  (eq. 43) times the overlap (eq. 44); parts no valid sonar pair covers are bridged by the last robust
  sonar velocity with a large variance ("held"; in covariance mode the graph bridges such a gap from both
  its ends instead, ``graph.GraphEmitter``).  The velocity is the pair's constant body twist (the
  SE(2) logarithm of its motion), so the parts of a pair compose back to exactly its motion; splitting
  x, y and yaw linearly instead turns each part's translation by the yaw of the parts before it (2 Hz
  sonar, 10 Hz camera, 0.5 m/s in a 2 deg/s turn: 0.099 m sideways over 15 m, 0.66 %);
- the camera's 6-DOF motion of that frame pair: metric when the camera measured its own scale
  (plane homography), else its unit translation times the sonar speed (eq. 45-47).  A rejected camera
  pair reuses the last robust camera estimate with the maximum variance in ``inliers`` mode (the
  dissertation's behaviour) and adds nothing in ``covariance`` mode.

The builder is streaming: motions of either sensor may arrive in any order; duplicates and motions
older than the last committed node are dropped and counted.  A step is committed once the sonar has
covered it, or once the camera is ``max_wait`` seconds ahead of a silent sonar.  No GTSAM here.
"""

from __future__ import annotations

import bisect
import functools
import math
from collections import Counter, deque
from dataclasses import dataclass, field

import numpy as np

from ..config import FusionConfig
from ..core.geometry import euler_zyx_to_matrix, matrix_to_euler_zyx, rot_z, se2_exp, se2_log, se3
from ..core.types import SONAR_AXES, Motion
from .noise import camera_variance, sonar_variance

EPS = 1e-6  # s: stamps closer than this are the same instant


@dataclass
class SonarPart:
    d: np.ndarray  # dx, dy, dyaw over the step, body frame of t0
    cov: np.ndarray  # 3x3
    source: str  # measured | held | mixed
    inliers: int
    #: the body twist (per second) of the latest valid sonar pair over the step, its covariance and the
    #: pair's duration (None where no valid pair covers the step): a gap's edges (``gap_model: smooth``)
    rate: np.ndarray | None = None
    rate_cov: np.ndarray | None = None
    rate_dur: float = 0.0


@dataclass
class CameraPart:
    T: np.ndarray  # 4x4 T_body0_body1
    cov: np.ndarray  # 6x6, axis order x y z roll pitch yaw (only ``axes`` rows and columns mean anything)
    source: str  # measured | robust
    scale: str  # own (metric from the camera) | sonar (eq. 45-47)
    inliers: int
    model: str
    #: the axes the camera measured: all six, or x, y, yaw (the whole-frame alignment on faint ice)
    axes: np.ndarray = field(default_factory=lambda: np.ones(6, bool))


@dataclass
class Step:
    t0: float
    t1: float
    sonar: SonarPart
    camera: CameraPart | None

    def initial_params(self) -> list[float]:
        """Initial relative pose as x, y, z, roll, pitch, yaw: the average of both sensors where both
        measured (section 8.3)."""
        x, y, yaw = self.sonar.d.tolist()
        v = [x, y, 0.0, 0.0, 0.0, yaw]
        if self.camera is not None:
            T = self.camera.T
            cy, cp, cr = matrix_to_euler_zyx(T)
            c = [float(T[0, 3]), float(T[1, 3]), float(T[2, 3]), cr, cp, cy]
            for k, measured in enumerate(self.camera.axes.tolist()):  # only what the camera measured
                if measured:
                    v[k] = 0.5 * (v[k] + c[k]) if k in _XY_YAW_IDX else c[k]
        return v

    def initial(self) -> np.ndarray:
        """:meth:`initial_params` as a 4x4 transform."""
        v = self.initial_params()
        return se3(euler_zyx_to_matrix(v[5], v[4], v[3]), v[:3])


_XY_YAW_IDX = tuple(int(i) for i in np.flatnonzero(SONAR_AXES))  # x, y, yaw: what the sonar measures
_XY_YAW = np.ix_(_XY_YAW_IDX, _XY_YAW_IDX)  # their rows and columns of a 6x6 covariance


def _sonar_vec(m: Motion) -> tuple[float, float, float]:
    T = m.T
    return float(T[0, 3]), float(T[1, 3]), math.atan2(T[1, 0], T[0, 0])


def _sonar_cov(m: Motion) -> np.ndarray | None:
    if m.covariance is None:
        return None
    c = np.asarray(m.covariance, float)[_XY_YAW]
    return c if np.isfinite(c).all() and (c.diagonal() > 0).all() else None


def camera_speed(unit: np.ndarray, v_son: np.ndarray, rule: str = "eq45") -> float:
    """Speed for a unit camera translation from the sonar's x, y velocity.

    ``eq45``: the dissertation's eq. 45 (x-component ratio when the motion is along x, y when along y,
    the mean of both otherwise; the sonar's own speed when the camera moved mostly vertically).
    ``projection``: the least-squares length that makes the camera's horizontal direction best match
    the sonar's velocity."""
    ux, uy = float(unit[0]), float(unit[1])
    vx, vy = float(v_son[0]), float(v_son[1])
    if abs(ux) < 0.1 and abs(uy) < 0.1:
        return math.hypot(vx, vy)
    if rule == "projection":
        return max(0.0, (ux * vx + uy * vy) / (ux * ux + uy * uy))
    if abs(uy) < 0.1:
        return vx / ux
    if abs(ux) < 0.1:
        return vy / uy
    return vx / (2 * ux) + vy / (2 * uy)


@dataclass
class _Stream:
    """Pending motions of one sensor, sorted by t0.  Consumed from the front through a head index (a
    ``list.pop(0)`` per node would make long batch runs quadratic)."""

    items: list = field(default_factory=list)
    head: int = 0
    seen: set = field(default_factory=set)
    until: float = -math.inf  # latest t1 seen
    seen_kept: int = 0  # keys left by the last ``forget_before``

    def forget_before(self, t: float) -> None:
        """Forget the keys of motions ending by ``t`` (any such motion is late anyway), once the set has
        doubled since the last time (a batch adds every motion first: pruning whenever it held more than
        a few thousand keys made a long batch quadratic)."""
        if len(self.seen) > max(4096, 2 * self.seen_kept):
            self.seen = {k for k in self.seen if k[1] > t}
            self.seen_kept = len(self.seen)

    def add(self, m: Motion) -> bool:
        key = (round(m.t0, 6), round(m.t1, 6))
        if key in self.seen or not m.t1 > m.t0:
            return False
        self.seen.add(key)
        bisect.insort(self.items, m, lo=self.head, key=lambda q: q.t0)
        self.until = max(self.until, m.t1)
        return True

    def __bool__(self) -> bool:
        return self.head < len(self.items)

    def first(self) -> Motion:
        return self.items[self.head]

    def pop(self) -> Motion:
        m = self.items[self.head]
        self.head += 1
        if self.head > 4096 and self.head * 2 > len(self.items):
            del self.items[: self.head]
            self.head = 0
        return m

    def pending(self):
        for i in range(self.head, len(self.items)):
            yield self.items[i]


class BiasFit:
    """A camera bias against the sonar, ``r = b x`` (x: the camera's step length; r: its disagreement with
    the sonar over the step), by weighted least squares through the origin with exponential
    forgetting and a zero-mean prior; each r is clipped at ``clip`` sigma about the current fit
    (Huber-like: on faint first-year ice a few camera pairs that pass the gate are 0.5 deg off, p99,
    and without the clip one such stretch swung the heading drift by 90 mdeg per metre)."""

    def __init__(self, prior: float, clip: float = 3.0):
        self.prior, self.clip = float(prior), float(clip)  # prior: 1 / sigma_b^2
        self.a = self.b = 0.0  # forgotten sums of x^2 / var and x r / var

    @property
    def value(self) -> float:
        return self.b / (self.a + self.prior)

    def update(self, x: float, r: float, var: float, lam: float) -> None:
        """One step: regressor ``x``, disagreement ``r`` of variance ``var``, forgetting factor ``lam``."""
        if not var > 0:
            return
        pred, lim = self.value * x, self.clip * math.sqrt(var)
        r = min(max(r, pred - lim), pred + lim)
        self.a = lam * self.a + x * x / var
        self.b = lam * self.b + x * r / var


class StepBuilder:
    """Streaming Figure 100.  ``add_sonar``/``add_camera`` in any order, then ``steps()`` for the steps
    that are ready; ``steps(final=True)`` at the end of the data."""

    _win_sums: list | tuple = ()  # class defaults: a checkpoint written before these existed still loads
    _win_appends = 0
    _sonar_yaw_mean = 1.0
    _spin_window: deque | None = None  # turns on the spot: (clock, yaw innovation, camera var, sonar var)
    _spin_sums = (0.0, 0.0, 0.0)
    _spin_mean = 1.0
    _spin_clock = 0.0
    _camera_peak = 1.0  # the largest camera inflation so far
    _sonar_yaw_peak = 1.0  # ... and sonar yaw inflation
    _rates: dict | None = None  # per pending sonar pair (t0, t1): its twist per second and covariance
    #: the camera's biases against the sonar (``camera_bias_window``): heading drift, step scale, sideways slip
    _bias: tuple[BiasFit, BiasFit, BiasFit] | None = None

    def __init__(self, cfg: FusionConfig | None = None):
        self.cfg = cfg or FusionConfig()
        self.son = _Stream()
        self.cam = _Stream()
        self.t_last: float | None = None
        self.dropped = Counter()
        self._robust_v = np.zeros(3)  # last robust sonar body twist (vx, vy, yaw rate), per s
        self._robust_cam: tuple[Motion, float] | None = None  # last robust camera motion and its dt
        self._sonar_seen_valid = False
        self._t_start = -math.inf
        self._inflation = 1.0  # camera covariance scale learnt from its disagreement with the sonar
        self._nis_mean = 1.0
        self._win_mean = 1.0
        self._window: deque = deque()  # (clock, innovation, camera variance, sonar variance, measured) on x, y, yaw
        self._win_sums: list = []  # their sums over the window (innovation, camera, sonar, measured count)
        self._win_appends = 0
        self._clock = 0.0  # s of camera steps compared with the sonar
        self._sonar_yaw_mean = 1.0  # running mean of the sonar's normalised yaw disagreement on turns on the spot

    # -- input ---------------------------------------------------------------------------------------
    def add_sonar(self, m: Motion) -> None:
        self._add(self.son, m, "sonar")

    def add_camera(self, m: Motion) -> None:
        self._add(self.cam, m, "camera")

    def _add(self, stream: _Stream, m: Motion, name: str) -> None:
        if self.t_last is not None and m.t1 <= self.t_last + EPS:
            self.dropped[f"{name} late"] += 1
        elif not stream.add(m):
            self.dropped[f"{name} duplicate or empty"] += 1

    # -- output --------------------------------------------------------------------------------------
    def steps(self, final: bool = False) -> list[Step]:
        out: list[Step] = []
        if self.t_last is None:
            firsts = [s.first().t0 for s in (self.cam, self.son) if s]
            if not firsts or (not final and not self.cam and self.son.until - min(firsts) < self.cfg.max_wait):
                return out
            self.t_last = self._t_start = min(firsts)
        while True:
            step_to = self._next_node(final)
            if step_to is None:
                break
            out.append(self._make_step(self.t_last, step_to))
            self.t_last = step_to
            self._prune()
        return out

    def _sonar_ready(self, t: float, final: bool) -> bool:
        latest = max(self.cam.until, self.son.until)
        heard = max(self.son.until, self._t_start)  # a sonar not heard from yet counts from the start
        return final or self.son.until >= t - EPS or latest - heard > self.cfg.max_wait

    def _next_node(self, final: bool) -> float | None:
        cams = self.cam
        while cams and cams.first().t0 < self.t_last - EPS:  # overlaps what is committed
            cams.pop()
            self.dropped["camera overlapping"] += 1
        if cams:
            c = cams.first()
            if abs(c.t0 - self.t_last) <= EPS:
                return c.t1 if self._sonar_ready(c.t1, final) else None
            # camera frames missing up to c.t0: bridge, at sonar stamps when the gap is long
            if not self._sonar_ready(c.t0, final):
                return None
            if c.t0 - self.t_last > self.cfg.gap:
                s = self._sonar_stamp_after(self.t_last, c.t0 - self.cfg.gap / 2)
                if s is not None:
                    return s
            return c.t0
        # no camera pending: the camera is silent; follow the sonar once it is well ahead
        horizon = self.son.until if final else self.son.until - self.cfg.max_wait
        if self.cam.until > self.son.until - self.cfg.max_wait and not final:
            return None
        s = self._sonar_stamp_after(self.t_last, horizon)
        return s

    def _sonar_stamp_after(self, t: float, limit: float) -> float | None:
        for m in self.son.pending():
            if m.t0 > limit + EPS:
                break
            if t + EPS < m.t1 <= limit + EPS:
                return m.t1
        return None

    def _prune(self) -> None:
        ms = self.son
        while ms and ms.first().t1 <= self.t_last + EPS:
            m = ms.pop()
            if self._rates:
                self._rates.pop((m.t0, m.t1), None)
        for st in (self.son, self.cam):
            st.forget_before(self.t_last)

    # -- one step ------------------------------------------------------------------------------------
    def _make_step(self, a: float, b: float) -> Step:
        sonar = self._sonar_part(a, b)
        spin = self._spinning(sonar)
        k = self.sonar_yaw_inflation  # learnt from the turns on the spot before this step
        cam = None
        cams = self.cam
        if cams and abs(cams.first().t0 - a) <= EPS and abs(cams.first().t1 - b) <= EPS:
            cam = self._camera_part(cams.pop(), sonar, spin)
        if spin and k > 1.0:
            sonar.cov = _yaw_scaled(sonar.cov, k)
        return Step(a, b, sonar, cam)

    def _spinning(self, sonar: SonarPart) -> bool:
        """Whether the step is a turn on the spot (``spin_turn``), by the sonar's measured motion."""
        cfg = self.cfg
        if not (cfg.noise == "covariance" and cfg.adaptive and cfg.spin_turn > 0 and sonar.source == "measured"):
            return False
        d = sonar.d.tolist()
        return math.degrees(abs(d[2])) > cfg.spin_turn * math.hypot(d[0], d[1])

    @property
    def inflation_peaks(self) -> tuple[float, float]:
        """The largest camera and sonar-yaw inflation factors reached so far."""
        return self._camera_peak, self._sonar_yaw_peak

    @property
    def camera_inflation(self) -> float:
        """The factor on the camera's covariance (``adaptive``), at least 1."""
        return self._inflation

    @property
    def sonar_yaw_inflation(self) -> float:
        """The factor on the sonar's yaw variance on turns on the spot (``spin_turn``), at least 1."""
        return max(1.0, self._sonar_yaw_mean, self._spin_mean)

    def _spin_windowed(self, e: float, cam: float, son: float, dt: float) -> None:
        """The roles-swapped ``_windowed`` of turns on the spot: the sonar's yaw variance scale from
        the yaw innovations summed over ``consistency_window`` seconds of turning, the camera's own
        variance taken as right.  A sonar yaw bias that persists through a spin (multi-year relief
        under its tilted fan: -9 mdeg a 1 deg pair on the yaw-only missions, 17-22 times the variance it
        claims over 4 pairs) adds in amplitude there, which the per-step estimate averages away."""
        if self._spin_window is None:
            self._spin_window, self._spin_sums = deque(), (0.0, 0.0, 0.0)
        w = self._spin_window
        self._spin_clock += dt
        w.append((self._spin_clock, e, cam, son))
        E, C, S = self._spin_sums
        E, C, S = E + e, C + cam, S + son
        while w and w[0][0] <= self._spin_clock - self.cfg.consistency_window:
            _, e0, c0, s0 = w.popleft()
            E, C, S = E - e0, C - c0, S - s0
        self._spin_sums = (E, C, S)
        if w[-1][0] - w[0][0] < 0.8 * self.cfg.consistency_window - dt:
            return
        f = max(0.0, E * E - C) / max(S, 1e-30)
        rate = min(1.0, dt / (_WINDOWS_AVERAGED * self.cfg.consistency_window))
        self._spin_mean = _running_mean(self._spin_mean, f, rate)

    def _sonar_rate(self, m: Motion) -> tuple[np.ndarray, np.ndarray | None]:
        """A sonar pair's constant body twist per second (its parts compose back to its motion) and its
        x, y, yaw covariance (None: the inlier model stands in), worked out once per pair (a pair
        overlaps several steps)."""
        if self._rates is None:
            self._rates = {}
        key = (m.t0, m.t1)
        r = self._rates.get(key)
        if r is None:
            c = _sonar_cov(m)
            share = self.cfg.sonar_correlation
            if c is not None and share < 1:
                var = np.diag(c.diagonal())
                c = var + share * (c - var) if share > 0 else var
            r = self._rates[key] = (se2_log(*_sonar_vec(m)) / (m.t1 - m.t0), c)
        return r

    def _sonar_part(self, a: float, b: float) -> SonarPart:
        cfg = self.cfg
        d = np.zeros(3)
        cov = np.zeros((3, 3))
        covered = 0.0
        n_min = None
        rate = None
        for m in self.son.pending():  # sorted by t0 and pruned behind the last node: a few are looked at
            if m.t0 >= b - EPS:
                break
            if m.t1 <= a + EPS:
                continue
            ov = min(b, m.t1) - max(a, m.t0)
            if ov <= 0:
                continue
            if not m.valid:
                continue
            dur = m.t1 - m.t0
            v, c = self._sonar_rate(m)
            if m.inliers >= cfg.t_inliers or not self._sonar_seen_valid:
                self._robust_v = v
                self._sonar_seen_valid = True
            d += v * ov
            if cfg.noise == "covariance" and c is not None:
                cov += c * (ov / dur)
            else:
                sv = sonar_variance(m.inliers, cfg.t_inliers)
                c = np.diag([sv.translation, sv.translation, sv.rotation])
                cov += c * (ov / dur if cfg.noise == "covariance" else 1.0)
            rate = (v, c / (dur * dur), dur)
            covered += ov
            n_min = m.inliers if n_min is None else min(n_min, m.inliers)
        gap = (b - a) - covered
        if gap > EPS:
            d += self._robust_v * gap
            if cfg.noise == "covariance":
                held = [cfg.hold_velocity_sigma ** 2] * 2 + [math.radians(cfg.hold_yaw_rate_sigma_deg) ** 2]
                cov += np.diag(held) * gap * gap
            else:
                sv = sonar_variance(0, cfg.t_inliers)
                cov = np.diag([sv.translation, sv.translation, sv.rotation])
            n_min = 0
        if cfg.noise == "inliers" and covered > EPS and gap <= EPS:
            sv = sonar_variance(n_min, cfg.t_inliers)  # one variance per step, as the dissertation
            cov = np.diag([sv.translation, sv.translation, sv.rotation])
        source = "measured" if gap <= EPS else ("held" if covered <= EPS else "mixed")
        return SonarPart(se2_exp(d), cov, source, int(n_min or 0), *(rate or (None, None, 0.0)))

    def _camera_part(self, m: Motion, sonar: SonarPart, spin: bool = False) -> CameraPart | None:
        cfg = self.cfg
        dt = m.t1 - m.t0
        source = "measured"
        if m.valid:
            if m.inliers >= cfg.t_inliers or self._robust_cam is None:
                self._robust_cam = (m, dt)
        else:
            if cfg.noise == "covariance" or self._robust_cam is None:
                return None
            rm, rdt = self._robust_cam
            m = Motion(m.t0, m.t1, _scaled_motion(rm.T, dt / rdt), rm.axes, rm.scale_known, 0, None, True, "",
                       dict(rm.extra))
            source = "robust"
        inliers = m.inliers if source == "measured" else 0
        T = np.array(m.T, float)
        sonar_t = 0.5 * float(sonar.cov[0, 0] + sonar.cov[1, 1])
        if m.scale_known and (cfg.camera_metric == "own" or sonar.source != "measured"):
            scale = "own"
            var = camera_variance(inliers, None, cfg.t_inliers)
        else:
            scale = "sonar"
            t = T[:3, 3]
            n = np.linalg.norm(t)
            unit = t / n if n > 1e-12 else np.zeros(3)
            speed = camera_speed(unit, sonar.d[:2] / dt, cfg.camera_scale) if n > 1e-12 else 0.0
            T[:3, 3] = dt * speed * unit  # eq. 46-47
            var = camera_variance(inliers, sonar_t, cfg.t_inliers)
        axes = np.asarray(m.axes, bool)
        every = bool(axes.all())
        mc = None if m.covariance is None else np.asarray(m.covariance, float)
        if cfg.noise == "covariance" and mc is not None and np.isfinite(mc if every else mc[np.ix_(axes, axes)]).all():
            cov = (mc if every else np.where(np.outer(axes, axes), mc, 0.0)) * self._inflation
        else:
            cov = np.diag([var.translation] * 3 + [var.rotation] * 3)
            if cfg.noise == "covariance":
                cov = cov * self._inflation  # the inlier model stands in for a missing covariance
        if source == "measured":
            kept = self._consistent(T, cov, sonar, dt, axes, every, spin)
            if kept is None:
                return None
            if not kept.all() and axes.all():
                axes = kept
                cov = np.where(np.outer(axes, axes), cov, 0.0)
        if cfg.camera_bias_window > 0 and cfg.noise == "covariance" and source == "measured":
            # the gate and the inflation judged the camera as it measured: the fits are learnt from
            # the same sonar, and re-weighting the corrected camera against it counted that agreement
            # twice (heading and scale fits, correcting before the gate: s-curve with dropouts, fused
            # x / y / yaw 0.121 / 0.137 / 0.125 % against 0.094 / 0.097 / 0.096 after it; rectangle
            # 0.242 / 0.131 % / 0.658 deg against 0.275 / 0.123 / 0.681)
            T, raw = self._bias_corrected(T, axes, scale == "own")
            # learnt from robust pairs only (the dissertation's T_inliers): faint first-year pairs that
            # pass the gate carry the plane scale's and the tracks' own errors (fused x / y % with all
            # pairs against these: rectangle 0.253 / 0.081 -> 0.249 / 0.055, surge 0.096 / 0.382 ->
            # 0.097 / 0.373, s-curve 0.106 / 0.106 -> 0.104 / 0.105)
            # nor on a turn on the spot: the camera's translation there is its lever arm's swing over
            # the relief, and a step length of millimetres regressed on it learnt a step scale of +0.83
            # from 2 mm of swing (turning at 20 deg/s, sonar on the spot)
            if sonar.source == "measured" and inliers >= cfg.t_inliers and not spin:
                self._bias_update(raw, cov, sonar, dt)
        return CameraPart(T, cov, source, scale, inliers, str(m.extra.get("model", "")), axes.copy())

    #: rad/s: steps turning faster than this (by the sonar) do not enter the heading-drift fit.  Its
    #: regressor is the step length alone: a turn term regressed on the camera's (or the sonar's) own
    #: noisy yaw learns to cancel that noise (on straight lines it converged to ~1, a zero-turn prior
    #: in disguise)
    _STRAIGHT = math.radians(1.0)

    @property
    def camera_bias(self) -> tuple[float, float, float]:
        """The current estimates of the camera's biases against the sonar: heading drift (rad per metre
        travelled), step scale (its step length / the sonar's - 1) and sideways slip (m per metre)."""
        fits = self._bias
        return (0.0, 0.0, 0.0) if fits is None else tuple(f.value for f in fits)

    def _bias_corrected(self, T: np.ndarray, axes: np.ndarray, metric: bool) -> tuple[np.ndarray, tuple]:
        """``T`` with the camera biases estimated from the steps before taken off, and what the fits
        need of the raw motion: (yaw or None, step length, unit step direction in x, y or None)."""
        if self._bias is None:
            # priors 1 / sigma^2: 2 mrad per metre, several times the drift measured on rendered glides
            # (0.2-0.3 mrad/m), so the first straight steps, often on faint ice before the camera's
            # inflation has grown, cannot make it large (with 50 mrad/m the s-curve's reached -165 mdeg/m
            # in its first 25 s); 5 % of step length (the plane scale's bias per ice type: 0.96-1.01);
            # a sideways slip of 5 cm per metre (a 3 deg error of the camera mounting's yaw)
            self._bias = (BiasFit(2.5e5), BiasFit(400.0), BiasFit(400.0))
        heading, scale, slip = self._bias
        step = math.hypot(T[0, 3], T[1, 3])
        yaw = matrix_to_euler_zyx(T)[0] if axes[5] else None
        unit = T[:2, 3] / step if metric and axes[0] and axes[1] and step > 1e-9 else None
        corr = heading.value * step if yaw is not None else 0.0
        k, side = (scale.value, slip.value * step) if unit is not None else (0.0, 0.0)
        if corr != 0.0 or k != 0.0 or side != 0.0:
            T = T.copy()
            T[:3, :3] = rot_z(-corr) @ T[:3, :3]
            T[:3, 3] /= 1.0 + k
            T[1, 3] -= side
        return T, (yaw, step, unit)

    def _bias_update(self, raw: tuple, cov: np.ndarray, sonar: SonarPart, dt: float) -> None:
        (yaw, step, unit), lam = raw, math.exp(-dt / self.cfg.camera_bias_window)
        sd = sonar.d.tolist()
        if yaw is not None and abs(sd[2]) <= self._STRAIGHT * dt:
            self._bias[0].update(step, (yaw - sd[2] + math.pi) % (2 * math.pi) - math.pi,
                                 float(cov[5, 5] + sonar.cov[2, 2]), lam)
        if unit is not None:
            var = float(unit @ (cov[:2, :2] + sonar.cov[:2, :2]) @ unit)
            self._bias[1].update(step, step - (unit[0] * sd[0] + unit[1] * sd[1]), var, lam)
            self._bias[2].update(step, step * unit[1] - sd[1], float(cov[1, 1] + sonar.cov[1, 1]), lam)

    def _consistent(self, T: np.ndarray, cov: np.ndarray, sonar: SonarPart, dt: float, axes: np.ndarray,
                    every: bool, spin: bool = False) -> np.ndarray | None:
        """Gate the camera's motion against what else is known of the step: its x, y, yaw against the
        sonar's, its z, roll and pitch against the vehicle's motion model (``heave_walk``,
        ``attitude_walk_deg``); the normalised innovation squared is chi-square with 6 dof (with
        as many as the camera measured axes, ``camera_gate`` taken at the same tail probability).
        In covariance mode the running mean of NIS / 6 (Mehra's innovation-based adaptation)
        inflates the camera covariances that follow when the camera proves over-confident; on a turn
        on the spot (``spin``) the camera's yaw judges the sonar's instead (``spin_turn``).
        ``every``: the camera measured all six axes.  Returns the axes of the camera's motion to use
        (``axes``, or its rotation alone on a turn on the spot whose translation fails the gate and whose
        rotation passes it), None when it fails the gate."""
        cfg = self.cfg
        if sonar.source != "measured":
            return axes
        yaw, pitch, roll = matrix_to_euler_zyx(T)
        sd = sonar.d.tolist()
        e = [float(T[0, 3]) - sd[0], float(T[1, 3]) - sd[1], float(T[2, 3]), roll, pitch,
             (yaw - sd[2] + math.pi) % (2 * math.pi) - math.pi]
        # the gate uses the camera's own covariance: inflation re-weights what passes, it must not
        # let through what the camera itself would call inconsistent.  Turning on the spot, it uses the
        # sonar's yaw variance as inflated by the turns before (``sonar_yaw_inflation``): there the
        # sonar is the one on trial, and against its own claim it dropped the camera's good steps
        # (yaw-only multi-year: 64-169 of 719).  Python floats: a 6x6 numpy solve and its fancy
        # indexing were a third of the step builder's time
        infl = self._inflation
        S = (cov / infl).tolist()
        cam_d = [S[i][i] for i in _XY_YAW_IDX]
        sc = sonar.cov.tolist()
        k = self.sonar_yaw_inflation if spin else 1.0
        sg = sc if k == 1.0 else _yaw_scaled(sonar.cov, k).tolist()
        for a, i in enumerate(_XY_YAW_IDX):
            row, add = S[i], sg[a]
            for b, j in enumerate(_XY_YAW_IDX):
                row[j] += add[b]
        att = math.radians(cfg.attitude_walk_deg) ** 2 * dt
        S[2][2] += cfg.heave_walk ** 2 * dt
        S[3][3] += att
        S[4][4] += att
        ax = axes.tolist()
        idx = _SIX if every else [i for i in range(6) if ax[i]]
        nis = _nis(S, e, idx)
        if nis is None:
            return axes
        if spin and ax[5]:
            # turning on the spot, the camera's rotation needs no height and the sonar's yaw carries the
            # relief its tilted fan sees: the same moment estimate with the roles swapped, on yaw
            f = max(0.0, e[5] ** 2 - cam_d[2]) / max(sc[2][2], 1e-30)
            self._sonar_yaw_mean = _running_mean(self._sonar_yaw_mean, f, _ADAPT_RATE)
            if cfg.consistency_window > 0:
                self._spin_windowed(e[5], cam_d[2], sc[2][2], dt)
            self._sonar_yaw_peak = max(self._sonar_yaw_peak, self.sonar_yaw_inflation)
            self._window.clear()  # the sums over the window restart after the turn
            self._win_sums = []
        elif cfg.noise == "covariance" and cfg.adaptive and not spin:
            self._spin_window = None  # and the spin's sums restart at the next turn on the spot
            # moment estimate of the camera's variance scale on the axes the sonar shares:
            # e_k^2 ~ f * cam_kk + sonar_kk, with cam_kk the camera's own (uninflated) variance;
            # an axis the camera did not measure tells nothing of its variance (zeros, not counted)
            m3 = [ax[i] for i in _XY_YAW_IDX]
            e3 = [e[i] if m else 0.0 for i, m in zip(_XY_YAW_IDX, m3)]
            cam_kk = [c if m else 0.0 for c, m in zip(cam_d, m3)]
            son_kk = [sc[i][i] if m else 0.0 for i, m in enumerate(m3)]
            f = [max(0.0, e3[i] ** 2 - son_kk[i]) / max(cam_kk[i], 1e-30) for i in range(3) if m3[i]]
            if f:
                self._nis_mean = _running_mean(self._nis_mean, sum(f) / len(f), _ADAPT_RATE)
            if cfg.consistency_window > 0:
                self._windowed(e3, cam_kk, son_kk, dt, m3)
            self._inflation = max(1.0, self._nis_mean, self._win_mean)
            self._camera_peak = max(self._camera_peak, self._inflation)
        if cfg.camera_gate > 0 and nis > _gate(cfg.camera_gate, len(idx)):
            if spin and every and cfg.spin_rotation_only:
                # turning on the spot the camera's translation is its lever arm's swing over relief
                # (the up camera 0.4 m ahead of the turn axis: its x 3 mm off a 1 deg pair on yaw-only
                # multi-year, claiming 0.5), while its rotation needs no height: keep the rotation when
                # that alone is consistent (it gated 50-100 of 719 such steps there, whose sonar yaw
                # bias then made most of the fused error)
                rot = _ROTATION
                nr = _nis(S, e, rot)
                if nr is not None and nr <= _gate(cfg.camera_gate, len(rot)):
                    self.dropped["camera translation gated on a turn on the spot (rotation kept)"] += 1
                    return np.array([i in rot for i in range(6)])
            self.dropped["camera gated (disagrees with sonar and motion model)"] += 1
            return None
        return axes

    def _win_add(self, x: tuple, sign: int) -> None:
        (E, C, S, n), e, c, v, m = self._win_sums, x[1], x[2], x[3], x[4]
        for i in (0, 1, 2):
            E[i] += sign * e[i]
            C[i] += sign * c[i]
            S[i] += sign * v[i]
            n[i] += sign * (1 if m[i] else 0)

    def _windowed(self, e, cam_kk, son_kk, dt: float, measured) -> None:
        """Moment estimate of the camera's variance scale from the innovations summed over the last
        ``consistency_window`` seconds: independent errors add in variance, a bias that persists adds
        in amplitude, so a sum far above its predicted variance shows a correlated camera error that
        the per-step estimate averages away (the sonar's own variance is taken as right, as per step).
        ``e``, ``cam_kk``, ``son_kk``: three numbers each (x, y, yaw); ``measured``: which of them the
        camera measured (the others are zeros and not counted)."""
        w = self._window
        self._clock += dt
        if not w or not self._win_sums or self._win_appends >= 1000:  # running sums, remade from the window now and then
            self._win_sums = [[0.0] * 3, [0.0] * 3, [0.0] * 3, [0] * 3]
            for x in w:
                self._win_add(x, 1)
            self._win_appends = 0
        x = (self._clock, list(e), list(cam_kk), list(son_kk), [bool(m) for m in measured])
        w.append(x)
        self._win_add(x, 1)
        self._win_appends += 1
        while w and w[0][0] <= self._clock - self.cfg.consistency_window:
            self._win_add(w.popleft(), -1)
        if w[-1][0] - w[0][0] < 0.8 * self.cfg.consistency_window - dt:
            return  # the window is not yet full
        E, C, S, n = self._win_sums
        f = [max(0.0, E[i] * E[i] - S[i]) / max(C[i], 1e-30) for i in range(3) if n[i] > 0]
        if not f:
            return
        rate = min(1.0, dt / (_WINDOWS_AVERAGED * self.cfg.consistency_window))
        self._win_mean = _running_mean(self._win_mean, sum(f) / len(f), rate)


_SIX = [0, 1, 2, 3, 4, 5]
_ROTATION = [3, 4, 5]


#: per step: the running means of the adaptive inflation (``adaptive``) forget over ~50 steps
_ADAPT_RATE = 0.02
#: the running means of windowed sums (``consistency_window``) average about this many windows: consecutive
#: windows overlap (on the yaw-only missions 3 or 1 let the sonar's spin inflation follow first-year
#: turns, where the camera is the biased one: fused first-year 0.097-0.173 % against the sonar's 0.077-0.140)
_WINDOWS_AVERAGED = 10.0


def _running_mean(mean: float, f: float, rate: float) -> float:
    """An exponential running mean moved toward ``f`` (capped at 1e4: one wild step cannot blow it up)."""
    return mean + rate * (min(f, 1e4) - mean)


def _yaw_scaled(cov: np.ndarray, k: float) -> np.ndarray:
    """An x, y, yaw covariance with the yaw variance ``k`` times larger (its correlations kept)."""
    c = np.array(cov, float)
    r = math.sqrt(k)
    c[2, :] *= r
    c[:, 2] *= r
    return c


def _nis(S: list, e: list, idx: list) -> float | None:
    """``e[idx]^T S[idx, idx]^-1 e[idx]`` by Cholesky on Python floats (lists: a 6x6 numpy solve costs
    more in call overhead than in arithmetic); None when ``S[idx, idx]`` is not positive definite."""
    n = len(idx)
    L = [[0.0] * n for _ in range(n)]
    y = [0.0] * n
    for a in range(n):
        Sa, La = S[idx[a]], L[a]
        for b in range(a + 1):
            v, Lb = Sa[idx[b]], L[b]
            for k in range(b):
                v -= La[k] * Lb[k]
            if a == b:
                if not v > 0:
                    return None
                La[a] = math.sqrt(v)
            else:
                La[b] = v / Lb[b]
        v = e[idx[a]]
        for k in range(a):
            v -= La[k] * y[k]
        y[a] = v / La[a]
    return sum(v * v for v in y)


def _chi2_sf(x: float, dof: int) -> float:
    """Chi-square survival function of integer ``dof`` in closed form (Abramowitz & Stegun 26.4.4-5):
    even dof a Poisson sum, odd dof erfc plus a series (scipy.stats, imported for it, cost 0.9 s at the
    first partial gate of a process)."""
    h = 0.5 * x
    if dof % 2 == 0:
        term, total = 1.0, 1.0
        for i in range(1, dof // 2):
            term *= h / i
            total += term
        return math.exp(-h) * total
    term = math.sqrt(h) * 2.0 / math.sqrt(math.pi)  # (x/2)^(1/2) / Gamma(3/2)
    total = 0.0
    for i in range(1, (dof + 1) // 2):
        total += term
        term *= h / (i + 0.5)
    return math.erfc(math.sqrt(h)) + math.exp(-h) * total


@functools.lru_cache(maxsize=64)
def _gate(gate6: float, dof: int) -> float:
    """The chi-square threshold of ``dof`` degrees of freedom with the tail probability ``gate6`` has with 6
    (by bisection on the closed-form tail; cached, asked per camera step)."""
    if dof == 6:
        return gate6
    p = _chi2_sf(gate6, 6)
    lo, hi = 0.0, gate6 + 10.0
    while _chi2_sf(hi, dof) > p:
        hi *= 2.0
    for _ in range(100):
        mid = 0.5 * (lo + hi)
        lo, hi = (mid, hi) if _chi2_sf(mid, dof) > p else (lo, mid)
    return 0.5 * (lo + hi)


def _scaled_motion(T: np.ndarray, f: float) -> np.ndarray:
    """``T`` as a constant velocity held for ``f`` times its duration (yaw, pitch, roll and translation scaled)."""
    y, p, r = matrix_to_euler_zyx(T[:3, :3])
    return se3(euler_zyx_to_matrix(y * f, p * f, r * f), T[:3, 3] * f)


def build_steps(sonar: list[Motion], camera: list[Motion], cfg: FusionConfig | None = None) -> tuple[list[Step], Counter]:
    """All steps of two complete streams (batch use of :class:`StepBuilder`)."""
    b = StepBuilder(cfg)
    for m in sonar:
        b.add_sonar(m)
    for m in camera:
        b.add_camera(m)
    return b.steps(final=True), b.dropped
