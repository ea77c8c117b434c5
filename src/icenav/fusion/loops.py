"""Loop-closure factors (dissertation section 9.3: "Loop-closure constraints can be easily integrated
into the factor graph sensor fusion framework developed here").

A loop is a sonar registration of frame j against an earlier frame i (``icenav.sonar.loops``), a
``Motion`` from ``t_i`` to ``t_j`` like an odometry pair's.  The graph's nodes sit at camera stamps
(sonar stamps where the camera has none), so each end is carried to the node at or before it by the
sonar's body twist over the pair that ends there (as the fusion splits sonar pairs across camera
intervals; at most one camera interval, 0.1 s at 10 Hz).  The factor measures x, y and yaw only, as
the sonar's own factors do, with the registration's variances (and the share ``sonar_correlation``
of their correlation), and a robust kernel (``loop_robust``): one wrong loop would otherwise bend the
whole trajectory toward it.
"""

from __future__ import annotations

import bisect
import math
from collections import Counter
from dataclasses import dataclass, replace

import gtsam
import numpy as np

from ..config import FusionConfig
from ..core.geometry import matrix_to_euler_zyx, se3_inverse
from ..core.types import SONAR_AXES, Motion
from .factors import partial_between
from .steps import _scaled_motion

XY_YAW = np.flatnonzero(SONAR_AXES)  # x, y, yaw in the 6-axis order


def _offset(t: float, node_t: float, pairs: dict[float, Motion], starting: dict[float, Motion]) -> np.ndarray | None:
    """The body's motion from ``node_t`` to ``t`` (``node_t`` <= ``t``) at the constant twist of the sonar
    pair that ends at ``t`` (or, for the sonar's first frame, the one that starts there); None when
    neither is valid or the node lies further back than that pair's duration."""
    if t - node_t <= 1e-9:
        return np.eye(4)
    for m in (pairs.get(round(t, 6)), starting.get(round(t, 6))):
        if m is not None and m.valid and m.t1 - m.t0 > 0 and t - node_t <= m.t1 - m.t0 + 1e-9:
            return _scaled_motion(m.T, (t - node_t) / (m.t1 - m.t0))
    return None


def loop_factors(loops: list[Motion], sonar: list[Motion], node_stamps: list[float], cfg: FusionConfig
                 ) -> tuple[gtsam.NonlinearFactorGraph, Counter]:
    """The factors of the valid ``loops`` between the nodes at ``node_stamps`` (sorted, key = index),
    and a count of the loops used and dropped (why)."""
    g = gtsam.NonlinearFactorGraph()
    counts: Counter = Counter()
    ending, starting = {round(m.t1, 6): m for m in sonar}, {round(m.t0, 6): m for m in sonar}
    for L in loops:
        if not L.valid or L.covariance is None:
            counts["loops rejected by their check"] += 1
            continue
        ends = []
        for t in (L.t0, L.t1):
            k = bisect.bisect_right(node_stamps, t + 1e-6) - 1
            d = _offset(t, node_stamps[k], ending, starting) if k >= 0 else None
            ends.append((k, d))
        (ki, di), (kj, dj) = ends
        if di is None or dj is None or ki >= kj:
            counts["loops without nodes at their ends"] += 1
            continue
        M = di @ L.T @ se3_inverse(dj)  # node i -> node j
        c = np.asarray(L.covariance, float)[np.ix_(XY_YAW, XY_YAW)]
        c = np.diag(np.diag(c)) + cfg.sonar_correlation * (c - np.diag(np.diag(c)))
        meas = [M[0, 3], M[1, 3], matrix_to_euler_zyx(M[:3, :3])[0]]
        g.add(partial_between(ki, kj, SONAR_AXES, meas, c, cfg.loop_robust, cfg.loop_robust_k))
        counts["loops used"] += 1
    return g, counts


@dataclass
class LoopCalibration:
    """What one loop says of each sensor's yaw claims: how far its own chain of pairs over the loop's
    span misses the loop's yaw (``*_off``, rad), the standard deviation its pairs claimed for that chain
    (``*_sd``) and the factor on its yaw variances over the span (1: consistent, or not judged)."""

    t0: float
    t1: float
    sonar_off: float | None
    sonar_sd: float | None
    sonar_scale: float
    camera_off: float | None
    camera_sd: float | None
    camera_scale: float
    note: str = ""  # why the loop judged nothing, where it did not

    def as_dict(self) -> dict:
        f = lambda v: None if v is None else round(math.degrees(float(v)), 4)  # noqa: E731
        return {"t0": round(float(self.t0), 3), "t1": round(float(self.t1), 3), "sonar_off_deg": f(self.sonar_off),
                "sonar_sd_deg": f(self.sonar_sd), "sonar_yaw_variance_scale": round(float(self.sonar_scale), 3),
                "camera_off_deg": f(self.camera_off), "camera_sd_deg": f(self.camera_sd),
                "camera_yaw_variance_scale": round(float(self.camera_scale), 3), **({"note": self.note} if self.note else {})}


#: a sensor's chain is judged against a loop only when its valid pairs cover this share of the span
#: (the fusion bridges the rest by the other sensor: a chain with holes misses the loop by its holes)
CHAIN_COVERAGE = 0.95


#: two chains within this many sd of each other "agree" (and a loop both miss is not trusted to judge them)
AGREE_SIGMA = 3.0


class _Chains:
    """One sensor's pairs as arrays (stamps, yaw, yaw variance, valid), for summing over many loops' spans."""

    def __init__(self, motions: list[Motion]):
        self.t0 = np.array([m.t0 for m in motions], float)
        self.t1 = np.array([m.t1 for m in motions], float)
        self.valid = np.array([m.valid for m in motions], bool)
        self.yaw = np.array([matrix_to_euler_zyx(m.T[:3, :3])[0] if m.valid else 0.0 for m in motions], float)
        yaw = XY_YAW[2]
        self.var = np.array([float(np.asarray(m.covariance)[yaw, yaw]) if m.valid and m.covariance is not None else np.nan
                             for m in motions], float)

    def over(self, t0: float, t1: float) -> tuple[float, float] | None:
        """(summed yaw, summed yaw variance) of the valid pairs over [t0, t1] (the pairs at the ends by
        the share of them inside), or None when they cover less than ``CHAIN_COVERAGE`` of it or one
        of them has no yaw variance."""
        inside = np.clip(np.minimum(self.t1, t1) - np.maximum(self.t0, t0), 0.0, None)
        use = self.valid & (inside > 0)
        if not use.any() or not (np.isfinite(self.var[use]) & (self.var[use] > 0)).all():
            return None
        f = inside[use] / (self.t1[use] - self.t0[use])
        if inside[use].sum() < CHAIN_COVERAGE * (t1 - t0):
            return None
        return float(f @ self.yaw[use]), float(f @ self.var[use])


def _judged(chain: tuple[float, float] | None, loop_yaw: float, loop_var: float):
    """(off, sd, variance scale) of one sensor's chain against a loop: the scale makes the miss a
    one-sigma one where it is more (r^2 - loop variance over the chain's variance), never below 1."""
    if chain is None:
        return None, None, 1.0
    off = math.remainder(chain[0] - loop_yaw, 2 * math.pi)
    return off, math.sqrt(chain[1]), max(1.0, (off * off - loop_var) / chain[1])


def _yaw_scaled(motions: list[Motion], chains: _Chains, spans: list[tuple[float, float, float]]) -> list[Motion]:
    """``motions`` with the yaw variance (row and column) of each one overlapping a span multiplied by
    the largest scale of the spans it overlaps."""
    if not any(s > 1.0 for *_, s in spans):
        return motions
    k = np.ones(len(motions))
    for a, b, s in spans:
        if s > 1.0:
            k = np.where((chains.t1 > a) & (chains.t0 < b), np.maximum(k, s), k)
    out = list(motions)
    for i in np.flatnonzero(k > 1.0):
        m = motions[i]
        if m.covariance is not None:
            c = np.array(m.covariance, float)
            r, yaw = math.sqrt(k[i]), XY_YAW[2]
            c[yaw, :] *= r
            c[:, yaw] *= r
            out[i] = replace(m, covariance=c)
    return out


def loop_calibration(loops: list[Motion], sonar: list[Motion], camera: list[Motion]
                     ) -> tuple[list[Motion], list[Motion], list[LoopCalibration]]:
    """Each valid loop judges both sensors' yaw claims over its span: a sensor whose own chain of
    pairs misses the loop's yaw by more than the chain's claimed sd has its yaw variances there scaled
    up until the miss is one sigma (never down).  A loop's yaw is millidegrees right where the chains
    are tenths off, so it tells which sensor to believe where the two disagree, which their
    disagreement alone cannot: turning on the spot over multi-year relief the sonar is the one off
    (-0.9 deg after 360 deg, claiming 0.2), over first-year ice the camera.  Where both chains miss the
    loop on the same side and agree with each other (within ``AGREE_SIGMA``), the loop is the one in
    doubt and judges nothing.  Returns the sonar's and the camera's motions so scaled, and per loop what it found."""
    found, son_spans, cam_spans = [], [], []
    son_chains, cam_chains = _Chains(sonar), _Chains(camera)
    for L in loops:
        if not L.valid or L.covariance is None:
            continue
        ly = float(matrix_to_euler_zyx(L.T[:3, :3])[0])
        lv = float(np.asarray(L.covariance)[XY_YAW[2], XY_YAW[2]])
        so, ssd, ss = _judged(son_chains.over(L.t0, L.t1), ly, lv)
        co, csd, cs = _judged(cam_chains.over(L.t0, L.t1), ly, lv) if camera else (None, None, 1.0)
        note = ""
        if so is not None and co is not None and ss > 1.0 and cs > 1.0 and so * co > 0 and \
                abs(math.remainder(so - co, 2 * math.pi)) <= AGREE_SIGMA * math.hypot(ssd, csd):
            # two independent chains that agree with each other and both miss the loop on the same side:
            # the loop is the one to doubt (a wrong match the gate let through); scaling both would hand
            # it the heading.  On opposite sides the loop lies between them, as a right one would
            note, ss, cs = "the sensors agree with each other against the loop: not judged", 1.0, 1.0
        found.append(LoopCalibration(L.t0, L.t1, so, ssd, ss, co, csd, cs, note))
        son_spans.append((L.t0, L.t1, ss))
        cam_spans.append((L.t0, L.t1, cs))
    return _yaw_scaled(sonar, son_chains, son_spans), _yaw_scaled(camera, cam_chains, cam_spans), found
