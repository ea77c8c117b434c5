"""The dissertation's error figures (Tables 22-23), computed against truth.

- Maximum accumulated error: the largest deviation of the estimated x and y from the truth over the
  run, as a percentage of the distance travelled, and of the yaw as a percentage of the total
  rotation (the dissertation's s-curve: 0.31 deg of 720 deg = 0.04 %).
- Average frame-to-frame error: the mean absolute difference between estimated and true motion of
  each frame pair (x, y in metres; yaw in degrees), also as a percentage of the mean true step.

Both trajectories are expressed relative to their own first pose before comparing (odometry starts at
the origin), and the estimate is sampled at the truth's timestamps.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np

from ..core.errors import EvaluationError
from ..core.geometry import matrix_to_euler_zyx, se3_inverse, wrap_angle
from ..core.types import Motion, Trajectory


#: Dissertation Table 22: sonar odometry's maximum accumulated error (% of distance; yaw % of rotation),
#: by the reference scenario it was measured on (the upward all-ice datasets).
TABLE22 = {
    "surge-all-up": {"x": 0.40, "y": 0.73},
    "rectangle-all-up": {"x": 0.10, "y": 0.24},
    "scurve-all-up": {"x": 0.55, "y": 0.48, "yaw": 0.04},
    "yaw-firstyear-up": {"yaw": 0.06},
    "yaw-multiyear-up": {"yaw": 0.06},
    "yaw-platelet-up": {"yaw": 0.06},
    "yaw-frazil-up": {"yaw": 0.06},
}


@dataclass
class AxisError:
    metres_or_deg: float
    percent: float | None


@dataclass
class DissertationErrors:
    distance: float
    rotation_deg: float
    max_accumulated: dict[str, AxisError]
    frame_to_frame: dict[str, AxisError]
    #: the estimate's poses before the truth's first stamp or after its last: not judged
    outside_truth: int = 0

    def as_dict(self) -> dict:
        f = lambda d: {k: {"value": v.metres_or_deg, "percent": v.percent} for k, v in d.items()}  # noqa: E731
        return {"distance_m": self.distance, "rotation_deg": self.rotation_deg,
                "max_accumulated": f(self.max_accumulated), "frame_to_frame": f(self.frame_to_frame),
                "poses_outside_truth": self.outside_truth}


def _xy_yaw(traj: Trajectory) -> np.ndarray:
    T0i = se3_inverse(traj.poses[0])
    out = np.empty((len(traj), 3))
    for k, T in enumerate(traj.poses):
        R = T0i @ T
        out[k] = R[0, 3], R[1, 3], matrix_to_euler_zyx(R[:3, :3])[0]
    out[:, 2] = np.unwrap(out[:, 2])
    return out


def truth_from_first(truth: Trajectory, stamps: np.ndarray) -> np.ndarray:
    """(n, 3) x, y, unwrapped yaw of ``truth`` at ``stamps`` (interpolated: linear in x, y and unwrapped
    yaw), in the frame of its pose at the first stamp: what an odometry started at the origin there
    should read."""
    tr = _xy_yaw(truth)
    gt = np.column_stack([np.interp(stamps, truth.stamps, tr[:, k]) for k in range(3)])
    c, s = np.cos(gt[0, 2]), np.sin(gt[0, 2])
    d = gt[:, :2] - gt[0, :2]
    return np.column_stack([c * d[:, 0] + s * d[:, 1], -s * d[:, 0] + c * d[:, 1], gt[:, 2] - gt[0, 2]])


def inside_truth(estimate: Trajectory, truth: Trajectory) -> tuple[Trajectory, int]:
    """The poses of ``estimate`` within the truth's time span, and how many were left out; an
    ``EvaluationError`` when fewer than two are inside."""
    inside = (estimate.stamps >= truth.stamps[0]) & (estimate.stamps <= truth.stamps[-1])
    if inside.sum() < 2:
        raise EvaluationError(f"the truth ({truth.stamps[0]:.3f}-{truth.stamps[-1]:.3f} s) covers {int(inside.sum())} of "
                              f"the estimate's {len(estimate)} poses ({estimate.stamps[0]:.3f}-{estimate.stamps[-1]:.3f} s)")
    outside = int(len(estimate) - inside.sum())
    return (Trajectory(estimate.stamps[inside], estimate.poses[inside]) if outside else estimate), outside


def dissertation_errors(estimate: Trajectory, truth: Trajectory) -> DissertationErrors:
    """Errors of ``estimate`` against ``truth`` on the estimate's timestamps (truth interpolated), from
    the estimate's first pose the truth covers: poses before the truth's first stamp or after its
    last are left out and counted (``outside_truth``), not judged against a truth held at its ends (a
    truth sampled at other stamps, e.g. another sensor's, read a 360 deg spin's camera 0.15 % off
    where it was 0.05)."""
    estimate, outside = inside_truth(estimate, truth)
    gt_rel = truth_from_first(truth, estimate.stamps)
    est = _xy_yaw(estimate)
    dist = float(np.linalg.norm(np.diff(gt_rel[:, :2], axis=0), axis=1).sum())
    rot = float(np.abs(np.diff(gt_rel[:, 2])).sum())
    err = est - gt_rel
    err[:, 2] = wrap_angle(err[:, 2])
    pct = lambda v, base: (100.0 * v / base) if base > 1e-9 else None  # noqa: E731
    mx, my, myaw = np.abs(err[:, 0]).max(), np.abs(err[:, 1]).max(), np.degrees(np.abs(err[:, 2]).max())
    max_acc = {"x": AxisError(float(mx), pct(mx, dist)), "y": AxisError(float(my), pct(my, dist)),
               "yaw": AxisError(float(myaw), pct(myaw, np.degrees(rot)))}
    # frame to frame: motions in the body frame of each first pose
    def steps(p):
        dx, dy = np.diff(p[:, 0]), np.diff(p[:, 1])
        c, s = np.cos(p[:-1, 2]), np.sin(p[:-1, 2])
        return np.column_stack([c * dx + s * dy, -s * dx + c * dy, np.diff(p[:, 2])])

    se, sg = steps(est), steps(gt_rel)
    e = np.abs(se - sg)
    mean_step = np.abs(sg).mean(axis=0)
    f2f = {"x": AxisError(float(e[:, 0].mean()), pct(e[:, 0].mean(), mean_step[0])),
           "y": AxisError(float(e[:, 1].mean()), pct(e[:, 1].mean(), mean_step[1])),
           "yaw": AxisError(float(np.degrees(e[:, 2].mean())), pct(e[:, 2].mean(), mean_step[2]))}
    return DissertationErrors(dist, float(np.degrees(rot)), max_acc, f2f, outside)


def with_true_step_length(motions: list[Motion], truth: Trajectory) -> list[Motion]:
    """The dissertation's convention for camera odometry without scale (chapter 5.5, Table 11): each
    valid motion keeps its rotation and the direction of its translation, and takes the length of the
    true step between its stamps.  Rejected motions, and motions outside the truth, are left as they are
    (a motion with no translation keeps none).  Returns new motions; the input is not changed."""
    out = []
    for m in motions:
        P0, P1 = (truth.at(m.t0), truth.at(m.t1)) if m.valid else (None, None)
        t = m.T[:3, 3]
        n = float(np.linalg.norm(t))
        if P0 is None or P1 is None or n < 1e-12:
            out.append(m)
            continue
        T = m.T.copy()
        T[:3, 3] = t * (float(np.linalg.norm((se3_inverse(P0) @ P1)[:3, 3])) / n)
        out.append(replace(m, T=T, scale_known=True))
    return out
