"""Odometry tables of a run folder: ``odometry/<sensor>.csv``, one row per frame pair.

One place for their columns, how a ``Motion`` becomes a row and how a row becomes a ``Motion`` again
(the fusion reads what the odometry wrote).  Rejected pairs are rows too (``valid = 0`` and a reason).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from ..core.errors import FileFormatError
from ..core.geometry import euler_zyx_to_matrix, matrix_to_euler_zyx, rot_z, se3, tilt_to_up, up_to_tilt
from ..core.types import ALL_AXES, SONAR_AXES, Motion
from .tables import read_csv

SONAR_COLUMNS = ["t0", "t1", "dx", "dy", "dyaw", "inliers", "tracked", "residual", "covariance", "valid", "reason"]
CAMERA_COLUMNS = ["t0", "t1", "dx", "dy", "dz", "droll", "dpitch", "dyaw", "scale_known", "inliers", "model",
                  "valid", "reason", "covariance", "ice_roll", "ice_pitch"]
#: tables written before these existed still read; ice_roll, ice_pitch: the body's roll and pitch
#: against the ice plane at t1 when the camera measured them (``extra["ice_up"]``), else empty
_CAMERA_OPTIONAL = {"covariance", "ice_roll", "ice_pitch"}
_SONAR_COV = [0, 1, 5]  # x, y, yaw in the 6-axis order


def sonar_row(m: Motion) -> list:
    yaw = matrix_to_euler_zyx(m.T[:3, :3])[0]
    cov = m.covariance[np.ix_(_SONAR_COV, _SONAR_COV)].ravel() if m.covariance is not None else np.full(9, np.nan)
    return [f"{m.t0:.9f}", f"{m.t1:.9f}", f"{m.T[0, 3]:.6f}", f"{m.T[1, 3]:.6f}", f"{yaw:.8f}", m.inliers,
            m.extra.get("tracked", 0), f"{m.extra.get('residual', float('nan')):.5f}",
            " ".join(f"{v:.4g}" for v in cov), int(m.valid), m.reason]


def camera_row(m: Motion) -> list:
    yaw, pitch, roll = matrix_to_euler_zyx(m.T[:3, :3])
    cov = "" if m.covariance is None else " ".join(f"{v:.4g}" for v in np.asarray(m.covariance).ravel())
    up = m.extra.get("ice_up")
    tilt = ["", ""] if up is None else [f"{v:.8f}" for v in up_to_tilt(up)]
    return [f"{m.t0:.9f}", f"{m.t1:.9f}", *(f"{v:.6f}" for v in m.T[:3, 3]), f"{roll:.8f}", f"{pitch:.8f}",
            f"{yaw:.8f}", int(m.scale_known), m.inliers, m.extra.get("model", ""), int(m.valid), m.reason, cov, *tilt]


def _rows(path: Path, columns: list[str], optional=frozenset()):
    header, rows = read_csv(path)
    missing = [c for c in columns if c not in header and c not in optional]
    if missing:
        raise FileFormatError(path, f"missing column(s) {', '.join(missing)}: not an icenav odometry table")
    idx = {c: header.index(c) for c in columns if c in header}
    for n, r in enumerate(rows):
        if len(r) != len(header):
            raise FileFormatError(path, f"row {n + 2}: {len(r)} fields, header has {len(header)}")
        row = {c: "" for c in optional}
        row.update({c: r[i] for c, i in idx.items()})
        yield n + 2, row


def _num(path, line, row, *names):
    try:
        return [float(row[c]) for c in names]
    except ValueError:
        raise FileFormatError(path, f"row {line}: {', '.join(names)} must be numbers") from None


def _covariance(path, line, text: str, n: int, partial: bool = False) -> np.ndarray | None:
    """An n x n covariance written as n*n numbers; empty or non-finite: None (no covariance).
    ``partial``: NaN rows and columns (axes not measured) are kept; None only when nothing is finite."""
    fields = text.split()
    if not fields:
        return None
    if len(fields) != n * n:
        raise FileFormatError(path, f"row {line}: covariance must be {n * n} numbers, got {len(fields)}")
    try:
        c = np.array([float(v) for v in fields]).reshape(n, n)
    except ValueError:
        raise FileFormatError(path, f"row {line}: covariance must be {n * n} numbers") from None
    if partial:
        k = np.isfinite(np.diag(c))
        return c if k.any() and np.all(np.isfinite(c[np.ix_(k, k)])) else None
    return c if np.all(np.isfinite(c)) else None


def sonar_motion(r: dict, path: Path | str = "<row>", line: int = 0) -> Motion:
    """The Motion of one sonar table row (column name -> text)."""
    t0, t1, dx, dy, dyaw, inliers, valid = _num(path, line, r, "t0", "t1", "dx", "dy", "dyaw", "inliers", "valid")
    c3 = _covariance(path, line, r["covariance"], 3)
    cov = None
    if c3 is not None:
        cov = np.full((6, 6), np.nan)
        cov[np.ix_(_SONAR_COV, _SONAR_COV)] = c3
    extra = {"tracked": int(float(r["tracked"] or 0))}
    return Motion(t0=t0, t1=t1, T=se3(rot_z(dyaw), [dx, dy, 0.0]), axes=SONAR_AXES.copy(), scale_known=True,
                  inliers=int(inliers), covariance=cov, valid=bool(valid), reason=r["reason"], extra=extra)


def camera_motion(r: dict, path: Path | str = "<row>", line: int = 0) -> Motion:
    """The Motion of one camera table row (column name -> text)."""
    t0, t1, dx, dy, dz, roll, pitch, yaw, scale_known, inliers, valid = _num(
        path, line, r, "t0", "t1", "dx", "dy", "dz", "droll", "dpitch", "dyaw", "scale_known", "inliers", "valid")
    T = se3(euler_zyx_to_matrix(yaw, pitch, roll), [dx, dy, dz])
    cov = _covariance(path, line, r.get("covariance", ""), 6, partial=True)
    # the axes the camera measured: those with a variance (the faint-ice alignment gives x, y, yaw)
    axes = ALL_AXES.copy() if cov is None else np.isfinite(np.diag(cov))
    extra = {"model": r["model"]}
    if r.get("ice_roll", "") != "" or r.get("ice_pitch", "") != "":
        extra["ice_up"] = tilt_to_up(*_num(path, line, r, "ice_roll", "ice_pitch"))
    return Motion(t0=t0, t1=t1, T=T, axes=axes, scale_known=bool(scale_known), inliers=int(inliers),
                  covariance=cov, valid=bool(valid), reason=r["reason"], extra=extra)


def as_written(kind: str, row: list) -> Motion:
    """The Motion exactly as its table row will read back (``kind`` "sonar" | "camera"): what a live
    run fuses is what ``icenav fuse`` and a resumed run read from the file, to the last digit."""
    cols, parse = (SONAR_COLUMNS, sonar_motion) if kind == "sonar" else (CAMERA_COLUMNS, camera_motion)
    return parse({c: str(v) for c, v in zip(cols, row)})


def read_sonar_odometry(path: str | Path) -> list[Motion]:
    path = Path(path)
    return [sonar_motion(r, path, line) for line, r in _rows(path, SONAR_COLUMNS)]


def read_camera_odometry(path: str | Path) -> list[Motion]:
    path = Path(path)
    return [camera_motion(r, path, line) for line, r in _rows(path, CAMERA_COLUMNS, _CAMERA_OPTIONAL)]
