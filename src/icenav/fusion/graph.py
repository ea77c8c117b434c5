"""Steps -> GTSAM factors and initial values, one node per step end (section 8.3, Figures 99 and 103).

Per step ``k-1 -> k``:
- the sonar's x, y, yaw as a 3-component factor (:func:`~icenav.fusion.factors.partial_between`);
- in a gap of the sonar (steps no valid pair covers, ``gap_model: smooth``), instead of the held
  velocity: the step's body twist continues the step before's as a random walk, tied at the gap's two
  edges to the rates of the sonar pairs just before and just after it, so the smoother bridges the gap
  from both ends (a 20 s sonar silence in a turn over first-year ice, where the camera is blind too:
  s-curve fused 0.226 / 0.336 / 0.164 % held, 0.131 / 0.250 / 0.112 % bridged);
- the camera's 6-DOF ``BetweenFactorPose3`` when the step has one (x, y, yaw like the sonar's when
  that is all the camera measured: its whole-frame alignment on faint ice);
- where no camera constrains z, roll and pitch, a weak random walk on z, roll and pitch only, so the graph
  stays well-posed without pretending any sensor measured them;
- optional absolute aiding from ``nav/``: depth (z), heading (yaw), and altitude change (dz);
- a weak "level" prior on roll and pitch (3 deg by default): vehicles are passively stable in both,
  and without it the odometry-only roll and pitch random-walk until ZYX angles degenerate (iSAM2 then
  reports an indeterminate system after ~2500 nodes with the dissertation's camera variances).

The first node gets a prior at the origin (z at the measured depth when depth aiding is on), as the
dissertation's ``P0``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Callable

import gtsam
import numpy as np

from ..config import FusionConfig
from ..core.geometry import matrix_to_euler_zyx
from ..core.types import MOTION_AXES, SONAR_AXES
from .factors import (axis_prior, between6, depth_prior, gaussian, level_prior, partial_between, pose3,
                      twist_continuity, twist_prior, world_z_between)
from .steps import Step

WALK_AXES = ["z", "roll", "pitch"]  # the weak random walk where no camera measured them
_WALK_IDX = [MOTION_AXES.index(a) for a in WALK_AXES]

#: prior of the first node: the origin, known to 1 mm and 0.01 deg (never a zero sigma)
PRIOR_SIGMAS = np.array([1e-4, 1e-4, 1e-4, 1e-3, 1e-3, 1e-3])  # gtsam order: rotation, translation


@dataclass
class NavSeries:
    """Aiding series as callables of time (None when absent)."""

    depth: Callable[[float], float] | None = None
    heading: Callable[[float], float] | None = None
    altitude: Callable[[float], float] | None = None


@dataclass
class NewFactors:
    graph: gtsam.NonlinearFactorGraph
    values: gtsam.Values
    stamps: dict[int, float]


class GraphEmitter:
    """Turns steps into factors for a smoother; keys 0, 1, 2, ... in node order.  Keeps only the node
    count, the last stamp and, per node not yet taken by :meth:`pop_sources`, what constrained it, so a
    10-hour stream does not grow it."""

    def __init__(self, cfg: FusionConfig | None = None, nav: NavSeries | None = None):
        self.cfg = cfg or FusionConfig()
        self.nav = nav or NavSeries()
        self.count = 0  # nodes so far
        self.last_stamp: float | None = None
        self.sources: dict[int, tuple[str, str, str]] = {}  # per node: sonar, camera, camera scale
        self._init_last: gtsam.Pose3 | None = None
        self._alt_last: tuple[int, float] | None = None
        self._aid_last: dict[str, float] = {}
        self._prev_step: Step | None = None  # the last step (a gap's edges: ``gap_model: smooth``)
        self._bridging = False  # inside a sonar gap that began after a measured step

    def _aiding(self, key: int, t: float, g: gtsam.NonlinearFactorGraph) -> None:
        """Absolute factors on this node, each at most every ``interval`` (nav sensors are slower than
        the camera: the same depth sample must not be counted at every node); the level prior every
        ``level_interval``."""
        a = self.cfg.aiding
        due = lambda name, every: t - self._aid_last.get(name, -math.inf) >= every - 1e-9  # noqa: E731
        if a.depth and self.nav.depth is not None and due("depth", a.interval):
            g.add(depth_prior(key, self.nav.depth(t), a.depth_sigma))
            self._aid_last["depth"] = t
        if a.level and due("level", a.level_interval):
            g.add(level_prior(key, math.radians(a.level_sigma_deg)))
            self._aid_last["level"] = t
        if a.heading and self.nav.heading is not None and due("heading", a.interval):
            g.add(axis_prior(key, ["yaw"], [self.nav.heading(t)], gaussian(np.diag([math.radians(a.heading_sigma_deg) ** 2]))))
            self._aid_last["heading"] = t
        if a.altitude and self.nav.altitude is not None and due("altitude", a.interval):
            alt = self.nav.altitude(t)
            if self._alt_last is not None:
                # the ice is above: z_ice = z - altitude; level ice => dz = d(altitude)
                k0, alt0 = self._alt_last
                g.add(world_z_between(k0, key, alt - alt0, gaussian(np.diag([a.altitude_sigma ** 2]))))
            self._alt_last = (key, alt)
            self._aid_last["altitude"] = t

    def pop_sources(self, key: int) -> tuple[str, str, str]:
        return self.sources.pop(key, ("", "", ""))

    def _anchored(self, pose: gtsam.Pose3, t: float) -> gtsam.Pose3:
        """The initial guess with z and attitude taken from the absolute information where there is
        some (depth; level roll and pitch), so an odometry that drifts in pitch cannot start the
        optimiser from a tumbling vehicle."""
        a = self.cfg.aiding
        depth = a.depth and self.nav.depth is not None
        if not a.level and not depth:
            return pose
        p = pose.translation()
        if depth:
            p = np.array([p[0], p[1], self.nav.depth(t)])
        R = gtsam.Rot3.Yaw(matrix_to_euler_zyx(pose.rotation().matrix())[0]) if a.level else pose.rotation()
        return gtsam.Pose3(R, p)

    def _gap_factors(self, step: Step, dt: float, i: int, j: int, g: gtsam.NonlinearFactorGraph) -> bool:
        """``gap_model: smooth`` (covariance mode): a step no valid sonar pair covers ("held") gets no
        sonar factor; its body twist continues the step before's as a random walk
        (:func:`~icenav.fusion.factors.twist_continuity`), and the twists at the gap's two edges are
        tied to the latest valid sonar pair before it and the first after it
        (:func:`~icenav.fusion.factors.twist_prior`, the pair's rate with its own variance plus the
        walk's), so the gap is bridged from both ends instead of by the velocity before it.  Returns
        whether the step's sonar factor is replaced.  Before the sonar's first valid pair (a camera alone,
        or a sonar that starts late) steps keep the held velocity: there is no rate to start from, and a
        camera alone has no sonar to have learnt its over-confidence from (camera-only s-curve: 4.2 % held,
        33 % chained)."""
        cfg = self.cfg
        prev, self._prev_step = self._prev_step, step
        if cfg.gap_model != "smooth" or cfg.noise != "covariance" or prev is None:
            return False
        held = step.sonar.source == "held"
        walk = np.array([cfg.gap_velocity_walk, cfg.gap_velocity_walk, math.radians(cfg.gap_yaw_rate_walk_deg)]) ** 2
        prev_dt = max(prev.t1 - prev.t0, 1e-3)
        if held and self._bridging:
            g.add(twist_continuity(i - 1, i, j, prev_dt, dt, gtsam.noiseModel.Diagonal.Variances(walk * 0.5 * (prev_dt + dt))))
        elif held and prev.sonar.source != "held" and prev.sonar.rate is not None:  # the gap's first step
            r = prev.sonar
            g.add(twist_prior(i, j, dt, r.rate, gaussian(r.rate_cov + np.diag(walk * 0.5 * (r.rate_dur + dt)))))
            self._bridging = True
        elif not held and self._bridging:  # the first step after the gap: the rate measured after it
            r = step.sonar
            if r.rate is not None:
                g.add(twist_prior(i - 1, i, prev_dt, r.rate, gaussian(r.rate_cov + np.diag(walk * 0.5 * (r.rate_dur + prev_dt)))))
            self._bridging = False
        return held and self._bridging

    def start(self, t0: float) -> NewFactors:
        """The first node and its prior."""
        g, v = gtsam.NonlinearFactorGraph(), gtsam.Values()
        T0 = np.eye(4)
        a = self.cfg.aiding
        if a.depth and self.nav.depth is not None:
            T0[2, 3] = self.nav.depth(t0)
        if a.heading and self.nav.heading is not None:
            c, s = math.cos(self.nav.heading(t0)), math.sin(self.nav.heading(t0))
            T0[:2, :2] = [[c, -s], [s, c]]
        p0 = pose3(T0)
        g.add(gtsam.PriorFactorPose3(0, p0, gtsam.noiseModel.Diagonal.Sigmas(PRIOR_SIGMAS)))
        v.insert(0, p0)
        self._init_last = p0
        self.count, self.last_stamp = 1, t0
        self._prev_step, self._bridging = None, False
        self.sources = {0: ("", "", "")}
        self._aiding(0, t0, g)
        return NewFactors(g, v, {0: t0})

    def add(self, step: Step, previous_estimate: gtsam.Pose3 | None = None) -> NewFactors:
        """Factors and the initial value of the node that ends ``step``.  ``previous_estimate``: the
        smoother's current value of the previous node (streaming); else the running initial guess."""
        if not self.count:
            raise RuntimeError("GraphEmitter.start() first")
        cfg = self.cfg
        j = self.count
        i = j - 1
        g, v = gtsam.NonlinearFactorGraph(), gtsam.Values()
        s = step.sonar
        dt = max(step.t1 - step.t0, 1e-3)
        bridged = self._gap_factors(step, dt, i, j, g)
        if not bridged:
            g.add(partial_between(i, j, SONAR_AXES, s.d, s.cov, cfg.robust, cfg.robust_k))
        cam = step.camera
        if cam is not None and cam.axes.all():
            g.add(between6(i, j, cam.T, cam.cov, cfg.robust, cfg.robust_k))
        else:
            measured = cam.axes if cam is not None else np.zeros(6, bool)
            if cam is not None:  # some axes only (faint ice: x, y, yaw; a turn on the spot: the rotation)
                k = np.flatnonzero(measured)
                yaw, pitch, roll = matrix_to_euler_zyx(cam.T[:3, :3])
                meas = np.array([cam.T[0, 3], cam.T[1, 3], cam.T[2, 3], roll, pitch, yaw])[k]
                g.add(partial_between(i, j, k, meas, cam.cov[np.ix_(k, k)], cfg.robust, cfg.robust_k))
            att = math.radians(cfg.attitude_walk_deg) ** 2 * dt
            walk = [(a, v) for a, i, v in zip(WALK_AXES, _WALK_IDX, [cfg.heave_walk ** 2 * dt, att, att]) if not measured[i]]
            if walk:  # the vehicle's motion model on what nothing measured
                g.add(partial_between(i, j, [a for a, _ in walk], [0.0] * len(walk), np.diag([v for _, v in walk])))
        base = previous_estimate if previous_estimate is not None else self._init_last
        x, y, z, roll, pitch, yaw = step.initial_params()
        init = self._anchored(base.compose(gtsam.Pose3(gtsam.Rot3.Ypr(yaw, pitch, roll), np.array([x, y, z]))), step.t1)
        v.insert(j, init)
        self._init_last = init
        self.count += 1
        self.last_stamp = step.t1
        self.sources[j] = (s.source, cam.source if cam else "none", cam.scale if cam else "")
        self._aiding(j, step.t1, g)
        return NewFactors(g, v, {j: step.t1})
