"""How right were the loop closures?  Each candidate revisit of ``loops/<sonar>.csv``
(:mod:`icenav.sonar.loops`) against the truth.

A loop is a registration of two frames far apart in time: its error is the difference between the
motion it measured and the true motion between the two stamps (x, y in the body frame at the first
frame, yaw).  A correct registration is millimetres and hundredths of a degree off (the reference runs:
at most 3 mm and 20 mdeg); a wrong one (another place taken for this one) is off by about the revisit's
own distance.  ``wrong_m`` / ``wrong_deg`` draw that line; a wrong loop that the gate let through pulls
the whole fused trajectory, so the summary counts them apart.  For the rejected candidates the truth
says whether the rejection lost a real revisit: their true separation is reported beside the reason.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass

import numpy as np

from ..core.geometry import matrix_to_euler_zyx
from ..core.types import SONAR_AXES, Motion, Trajectory
from .consistency import motion_error, true_motion

#: a valid loop this far off the truth (m, or deg in yaw) is a wrong match, not an inaccurate one
WRONG_M = 0.25
WRONG_DEG = 1.0

_XY_YAW = tuple(int(i) for i in np.flatnonzero(SONAR_AXES))  # x, y, yaw in the 6-axis order of motion errors


@dataclass
class LoopCheck:
    t0: float
    t1: float
    valid: bool
    reason: str
    inliers: int
    true_distance_m: float | None  # between the two frames' body origins (None: no truth there)
    true_turn_deg: float | None  # heading difference, wrapped to +-180
    error: tuple[float, float, float] | None  # x, y (m), yaw (deg) of a valid loop
    z: tuple[float | None, float | None, float | None] | None  # error / claimed sd per axis (None: no sd)
    wrong: bool  # valid, and off by more than wrong_m or wrong_deg

    def as_dict(self) -> dict:
        return asdict(self)


def loop_checks(loops: list[Motion], truth: Trajectory, wrong_m: float = WRONG_M,
                wrong_deg: float = WRONG_DEG) -> list[LoopCheck]:
    """One :class:`LoopCheck` per candidate, in time order."""
    out = []
    for m in sorted(loops, key=lambda m: (m.t1, m.t0)):
        D = true_motion(truth, m.t0, m.t1)
        dist = turn = None
        if D is not None:
            dist = float(math.hypot(D[0, 3], D[1, 3]))
            turn = float(math.degrees(matrix_to_euler_zyx(D[:3, :3])[0]))
        err = z = None
        wrong = False
        if m.valid and D is not None:
            e = motion_error(m, truth)
            ex, ey, eyaw = (float(e[i]) for i in _XY_YAW)
            err = (ex, ey, math.degrees(eyaw))
            z = _z(m, (ex, ey, eyaw))
            wrong = math.hypot(ex, ey) > wrong_m or abs(err[2]) > wrong_deg
        out.append(LoopCheck(float(m.t0), float(m.t1), bool(m.valid), m.reason, int(m.inliers), dist, turn, err, z, wrong))
    return out


def _z(m: Motion, e: tuple[float, float, float]) -> tuple[float | None, ...] | None:
    """x, y, yaw errors over the sd the loop claimed."""
    if m.covariance is None:
        return None
    d = np.diag(np.asarray(m.covariance, float))[list(_XY_YAW)]  # 6 x 6, NaN on the axes not measured
    return tuple(float(v / math.sqrt(s)) if np.isfinite(s) and s > 0 else None for v, s in zip(e, d))


def loop_summary(checks: list[LoopCheck]) -> dict:
    """Counts and error figures of a run's loop candidates (errors over the valid, right ones; the wrong
    ones are counted, not averaged in)."""
    valid = [c for c in checks if c.valid and c.error is not None]
    right = [c for c in valid if not c.wrong]
    out = {"candidates": len(checks), "valid": sum(c.valid for c in checks), "wrong": sum(c.wrong for c in checks),
           "rejected": sum(not c.valid for c in checks)}
    if right:
        e = np.array([c.error for c in right])
        pos = np.hypot(e[:, 0], e[:, 1])
        out.update(position_error_rms_m=float(np.sqrt(np.mean(pos ** 2))), position_error_max_m=float(pos.max()),
                   yaw_error_rms_deg=float(np.sqrt(np.mean(e[:, 2] ** 2))), yaw_error_max_deg=float(np.abs(e[:, 2]).max()))
        zs = [c.z for c in right if c.z is not None]
        for k, axis in enumerate(("x", "y", "yaw")):
            v = [z[k] for z in zs if z[k] is not None]
            out[f"rms_z_{axis}"] = float(np.sqrt(np.mean(np.square(v)))) if v else None
    return out
