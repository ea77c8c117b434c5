"""Where a trajectory lost its heading and its scale: the errors it gained over each ice type.

A mission's figures (``metrics.dissertation_errors``) say how far a trajectory ended up off; over a
mixed-ice dive they do not say over which ice it went wrong, which is what decides whether a sensor or
its weight in the fusion is at fault (the 377 m all-ice s-curve: the sonar gains +1.0 deg of heading
over 148 deg of turns under multi-year ice and -0.7 deg under platelet, the up camera -0.15 and -2.5 deg).
Each interval between two consecutive poses of the estimate is given the ice type above the vehicle
at its middle (the simulator's per-frame labels, ``truth/labels.csv``), and per ice type this sums:

- ``yaw_deg``: the heading error gained, (estimated yaw change - true yaw change), unwrapped; summed
  over every ice type it is the trajectory's final heading error;
- ``distance_error_pct``: (estimated path length - true path length) over the true path length, both
  summed over the intervals: a step-scale error (a wrong altitude to the ice, a plane scale bias);
- the interval's true time, distance and turn, for scale.

The truth is interpolated at the estimate's stamps (linear in position and unwrapped yaw, as
``metrics.truth_from_first``); intervals outside the truth's time span are left out.  Pure numpy, no I/O.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass

import numpy as np

from ..core.errors import EvaluationError
from ..core.types import Trajectory
from .metrics import _xy_yaw, inside_truth, truth_from_first


@dataclass(frozen=True)
class IceShare:
    """What one trajectory gained while the vehicle was under one ice type."""

    seconds: float
    distance_m: float  # true path length
    turn_deg: float  # true |yaw change|, summed
    yaw_deg: float  # heading error gained (estimate - truth)
    distance_error_pct: float | None  # (estimated - true path length) / true path length, %; None below 1 cm

    def as_dict(self) -> dict:
        return asdict(self)


def labels_table(header: list[str], rows: list[list[str]], camera: str | None = None) -> tuple[np.ndarray, list[str], str]:
    """(stamps, ice types, camera) of ``truth/labels.csv`` (as ``io.tables.read_csv`` gives it) for one
    camera: ``camera``, else the first one listed.  The labels are per camera frame; an up-looking
    camera's labels name the ice above the vehicle."""
    try:
        ci, ti, ii = header.index("camera"), header.index("t"), header.index("ice_type")
    except ValueError as e:
        raise EvaluationError(f"labels without a {str(e).split()[0]} column") from None
    cams = list(dict.fromkeys(r[ci] for r in rows))
    if not cams:
        raise EvaluationError("no labelled frames")
    cam = camera if camera in cams else cams[0]
    sel = [r for r in rows if r[ci] == cam]
    t = np.array([float(r[ti]) for r in sel])
    order = np.argsort(t, kind="stable")
    return t[order], [sel[i][ii] for i in order], cam


def errors_by_ice(estimate: Trajectory, truth: Trajectory, label_t: np.ndarray, label_ice: list[str]) -> dict[str, IceShare]:
    """Per ice type (in the order first met), what ``estimate`` gained against ``truth`` there."""
    if len(label_t) == 0:
        raise EvaluationError("no labelled frames")
    est, _ = inside_truth(estimate, truth)
    st = np.asarray(est.stamps, float)
    gt = truth_from_first(truth, st)
    ex = _xy_yaw(est)
    d_yaw_err = np.diff(ex[:, 2]) - np.diff(gt[:, 2])
    d_true = np.linalg.norm(np.diff(gt[:, :2], axis=0), axis=1)
    d_est = np.linalg.norm(np.diff(ex[:, :2], axis=0), axis=1)
    mid = 0.5 * (st[:-1] + st[1:])
    k = np.zeros(len(mid), int)
    if len(label_t) > 1:  # the nearest label
        j = np.clip(np.searchsorted(label_t, mid), 1, len(label_t) - 1)
        k = np.where(mid - label_t[j - 1] <= label_t[j] - mid, j - 1, j)
    kinds = np.asarray(label_ice, dtype=object)[k]
    dt, turn = np.diff(st), np.abs(np.diff(gt[:, 2]))
    out: dict[str, IceShare] = {}
    for kind in dict.fromkeys(kinds.tolist()):
        m = kinds == kind
        dist = float(d_true[m].sum())
        out[str(kind)] = IceShare(float(dt[m].sum()), dist, float(np.degrees(turn[m].sum())),
                                  float(np.degrees(d_yaw_err[m].sum())),
                                  100.0 * float(d_est[m].sum() - dist) / dist if dist >= 0.01 else None)
    return out
