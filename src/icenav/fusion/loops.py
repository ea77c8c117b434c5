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
from collections import Counter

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
