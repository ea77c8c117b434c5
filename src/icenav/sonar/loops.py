"""Loop closures for the sonar: a frame registered directly against an earlier frame of the same place.

Odometry errors add up without bound; when the vehicle comes back to where it was (a turn on the spot
that completes a circle, a hover, a revisited station), the sonar frame there can be registered
against the earlier one, and that one relative motion constrains everything in between.  Dissertation
section 9.3 leaves the loop-closure problem open ("not possible in repetitive-texture environments
with no unique features ... can be easily integrated into the factor graph").  Speckle is what the
sonar odometry tracks, and it decorrelates as the sonar moves, so here a loop is a revisit of nearly
the same pose, within ``max_distance`` and ``max_yaw_deg`` of it by the sonar's own dead reckoning.
The 600 m rectangle's last frames pass 0.23 m from its first: registered against it after 1200 s,
x / y / yaw 0.2326 / -0.0170 m / -0.011 deg against the truth's 0.229 / -0.018 / 0.

:func:`loop_candidates` finds the pairs of frames, :func:`register` registers each (phase
correlation for the coarse motion, which captures metres, then the odometry's own tracker from there),
and :func:`check_loop` rejects, with a reason, a registration that the odometry between the two
frames cannot have drifted into (a wrong match would pull the whole trajectory).  No I/O here: ``pipeline.find_sonar_loops`` reads the frames and writes the table.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, replace

import numpy as np

from ..core.geometry import matrix_to_euler_zyx, se3_inverse, wrap_angle
from ..core.types import SONAR_AXES, Motion

XY_YAW = np.flatnonzero(SONAR_AXES)  # the sonar's axes (x, y, yaw) in the 6-axis order


@dataclass
class LoopParams:
    #: the path between the two frames: at least this far (m) or this much turned (deg), so a loop is
    #: a return, not the odometry's own next pair
    min_travel: float = 20.0
    min_turn_deg: float = 270.0
    min_gap_s: float = 20.0  # s between the two frames, at least
    #: how near the dead reckoning must put the later frame to the earlier one.  It has drifted by then
    #: (the 600 m rectangle's sonar is 1.5 m off in x at its end, the yaw-only multi-year spin 0.22 m
    #: from where it began), and the registration finds the rest: phase correlation captures up to
    #: ~2.2 m of offset on the simulator's fan (the rectangle's last frames against its first: 2.23 m
    #: registered, 3.2 m not), and LK then tracks from there
    max_distance: float = 2.5
    max_yaw_deg: float = 5.0
    lever: float = 5.0  # m: a yaw moves the fan's tracks as a translation of this many m per rad (the nearest frame wins)
    every_s: float = 10.0  # s: later frames of two loops at least this far apart (revisits of one place share their errors)
    #: the odometry's drift allowed between the two frames, the sd of the gate, on top of a floor:
    #: position per m travelled and per deg turned, heading per deg turned and per m travelled (about
    #: three times the worst seen: the 600 m rectangle's sonar 1.6 m and 0.9 deg, the yaw-only
    #: multi-year spin 0.22 m and 1.35 deg over 360 deg)
    drift_per_m: float = 0.02
    drift_m_per_deg: float = 0.001
    drift_per_deg: float = 0.01
    drift_deg_per_m: float = 0.005
    drift_floor_m: float = 0.05
    drift_floor_deg: float = 0.5
    gate: float = 16.27  # chi-square, 3 dof (p 0.999), of the registration against the dead reckoning
    min_inliers: int = 100

    def to_dict(self) -> dict:
        return asdict(self)


def _yaws(poses: np.ndarray) -> np.ndarray:
    """Unwrapped ZYX yaw of each pose (atan2(R10, R00), vectorised)."""
    return np.unwrap(np.arctan2(poses[:, 1, 0], poses[:, 0, 0]))


def _path_and_turn(poses: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(yaw, path length, total turn) along the poses, the last two cumulative from the first pose."""
    yaw = _yaws(poses)
    path = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(poses[:, :2, 3], axis=0), axis=1))])
    return yaw, path, np.concatenate([[0.0], np.cumsum(np.abs(np.diff(yaw)))])


def loop_candidates(stamps: np.ndarray, poses: np.ndarray, p: LoopParams | None = None) -> list[tuple[int, int]]:
    """Pairs ``(i, j)``, ``i < j``, of frames (``stamps`` (n,), dead-reckoned ``poses`` (n, 4, 4)) where
    the later frame revisits the earlier one's pose: the path between them is long (``min_travel`` or
    ``min_turn_deg``, and ``min_gap_s``) and the dead reckoning puts them within ``max_distance`` and
    ``max_yaw_deg``.  For each later frame the nearest earlier one (distance + ``lever`` x yaw); of those,
    the nearest pairs, no two of whose later frames are within ``every_s`` of each other; in time order."""
    from scipy.spatial import cKDTree

    p = p or LoopParams()
    stamps = np.asarray(stamps, float)
    poses = np.asarray(poses, float)
    n = len(stamps)
    if n < 2:
        return []
    xy = poses[:, :2, 3]
    yaw, path, turned = _path_and_turn(poses)
    max_yaw = math.radians(p.max_yaw_deg)
    # position and heading in one space, the heading on a circle scaled so that max_yaw_deg spans what
    # max_distance does: the ball then holds only frames near in both (a long hover turns through
    # every heading at one spot: a simulated 20000-frame one, 67 s with position alone, 12.8 s so, same pairs)
    scale = p.max_distance / max(2.0 * math.sin(max_yaw / 2.0), 1e-9)
    tree = cKDTree(np.column_stack([xy, scale * np.cos(yaw), scale * np.sin(yaw)]))
    radius = math.sqrt(2.0) * p.max_distance * (1.0 + 1e-9)
    best: list[tuple[float, int, int]] = []  # (cost, i, j): the nearest earlier frame of each later frame
    for j in range(n):
        near = np.asarray(tree.query_ball_point(tree.data[j], radius), int)
        near = near[near < j]
        near = near[np.linalg.norm(xy[near] - xy[j], axis=1) <= p.max_distance]
        if not len(near):
            continue
        far = ((path[j] - path[near] >= p.min_travel) | (turned[j] - turned[near] >= math.radians(p.min_turn_deg)))
        near = near[far & (stamps[j] - stamps[near] >= p.min_gap_s)]
        if not len(near):
            continue
        dyaw = np.abs(wrap_angle(yaw[j] - yaw[near]))
        near, dyaw = near[dyaw <= max_yaw], dyaw[dyaw <= max_yaw]
        if not len(near):
            continue
        cost = np.linalg.norm(xy[near] - xy[j], axis=1) + p.lever * dyaw
        k = int(np.argmin(cost))
        best.append((float(cost[k]), int(near[k]), j))
    chosen: list[tuple[int, int]] = []
    for _, i, j in sorted(best):  # the nearest revisits first, none within every_s of one already taken
        if all(abs(stamps[j] - stamps[jj]) >= p.every_s for _, jj in chosen):
            chosen.append((i, j))
    return sorted(chosen, key=lambda ij: ij[1])


def register(fine, coarse, img0, img1, t0: float, t1: float, altitude: float, predicted: np.ndarray) -> Motion:
    """Frame ``img1`` registered against ``img0`` across a loop: ``coarse`` (an estimator that captures
    large motions, phase correlation; None: none) finds the motion, and ``fine`` (lk-rigid, which
    takes a ``prior``) tracks its features from there; where the coarse one fails, from the dead
    reckoning's ``predicted`` motion.  ``extra["loop_start"]`` says which."""
    start, how = predicted, "dead reckoning"
    if coarse is not None:
        c = coarse.estimate(img0, img1, t0, t1, altitude)
        if c.valid:
            start, how = c.T, getattr(coarse, "name", "coarse")
    m = fine.estimate(img0, img1, t0, t1, altitude, prior=start) if getattr(fine, "accepts_prior", False) \
        else fine.estimate(img0, img1, t0, t1, altitude)
    m.extra = {**m.extra, "loop_start": how}
    return m


def drift_sd(poses: np.ndarray, i: int, j: int, p: LoopParams) -> np.ndarray:
    """(x, y, yaw) sd the dead reckoning may have drifted between frames ``i`` and ``j`` (the gate's)."""
    _, path, turned = _path_and_turn(poses[i:j + 1])
    travel, turn = float(path[-1]), math.degrees(float(turned[-1]))
    s_xy = p.drift_floor_m + p.drift_per_m * travel + p.drift_m_per_deg * turn
    s_yaw = math.radians(p.drift_floor_deg + p.drift_per_deg * turn + p.drift_deg_per_m * travel)
    return np.array([s_xy, s_xy, s_yaw])


def check_loop(m: Motion, predicted: np.ndarray, drift: np.ndarray, p: LoopParams) -> Motion:
    """``m`` (a registration of frame j against frame i) as it stands, or rejected with the reason:
    too few inliers, or a motion the dead reckoning (``predicted``, the 4x4 relative pose i -> j) cannot
    have drifted from by ``drift`` (x, y, yaw sd; chi-square with the registration's own covariance).
    The chi-square goes into ``extra["loop_chi2"]``."""
    if not m.valid:
        return m
    if m.inliers < p.min_inliers:
        return _rejected(m, f"too few inliers for a loop ({m.inliers} of {p.min_inliers})")
    D = se3_inverse(predicted) @ m.T
    e = np.array([D[0, 3], D[1, 3], matrix_to_euler_zyx(D[:3, :3])[0]])
    S = np.diag(drift ** 2)
    if m.covariance is not None:
        c = np.asarray(m.covariance)[np.ix_(XY_YAW, XY_YAW)]
        S = S + np.where(np.isfinite(c), c, 0.0)
    chi2 = float(e @ np.linalg.solve(S, e))
    m.extra = {**m.extra, "loop_chi2": chi2}
    if not chi2 <= p.gate:
        return _rejected(m, f"disagrees with the odometry (chi2 {chi2:.1f} above {p.gate:g}: "
                            f"{e[0] * 100:+.1f} / {e[1] * 100:+.1f} cm, {math.degrees(e[2]):+.2f} deg)")
    return m


def _rejected(m: Motion, why: str) -> Motion:
    return replace(m, valid=False, reason=why, extra=dict(m.extra))
