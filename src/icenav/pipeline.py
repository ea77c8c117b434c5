"""Loops over datasets and the files they produce; no algorithm lives here.

Results stream to ``<file>.partial`` while a run goes and are renamed when it ends, so an interrupted
run never leaves a file that looks whole, and the rows already computed are kept in the partial file.
"""

from __future__ import annotations

import csv
import os
from pathlib import Path
from typing import Callable

import numpy as np

from .core.errors import DatasetError
from .core.geometry import matrix_to_euler_zyx
from .core.types import Motion, Trajectory
from .io.dataset import Dataset
from .io.files import write_yaml
from .io.odometry import CAMERA_COLUMNS, SONAR_COLUMNS, camera_row, sonar_row
from .io.tum import write_tum



def integrate(motions: list[Motion], t_first: float, hold_velocity: bool = True) -> Trajectory:
    """Chain relative motions into poses starting at the identity.  A rejected motion is bridged by
    the last valid velocity (``hold_velocity``) or by no motion; it is never integrated as measured."""
    poses = [np.eye(4)]
    stamps = [t_first]
    last_v = None  # (T, dt) of the last valid motion
    for m in motions:
        dt = m.t1 - m.t0
        if m.valid:
            T = m.T
            last_v = (m.T, dt)
        elif hold_velocity and last_v is not None and last_v[1] > 0:
            from .core.geometry import rot_z, se3

            T0, dt0 = last_v
            yaw = matrix_to_euler_zyx(T0[:3, :3])[0] * dt / dt0
            T = se3(rot_z(yaw), T0[:3, 3] * dt / dt0)
        else:
            T = np.eye(4)
        poses.append(poses[-1] @ T)
        stamps.append(m.t1)
    return Trajectory(stamps, poses)


def _altitude_series(ds: Dataset, default: float | None):
    nav = ds.nav("altitude")
    if nav is not None and len(nav["t"]) >= 1:
        return lambda t: float(np.interp(t, nav["t"], nav["altitude"]))
    if default is None:
        raise DatasetError(ds.path / "nav" / "altitude.csv", "missing, and no --altitude given")
    return lambda t: float(default)


def _pick_sensor(ds: Dataset, kind: str, sensor_id: str | None, what: str):
    found = [s for s in ds.sensors.values() if s.type == kind and (sensor_id is None or s.id == sensor_id)]
    if not found:
        raise DatasetError(ds.path / "dataset.yaml", f"no {what}{f' {sensor_id!r}' if sensor_id else ''} in this dataset")
    return found[0]


def _stream_pairs(stream, out: Path, columns: list[str], estimate, row, progress) -> list[Motion]:
    """Estimate every consecutive frame pair of ``stream`` and stream one CSV row per pair to
    ``odometry/<sensor>.csv.partial`` (renamed when done).  ``estimate(img0, img1, t0, t1)`` -> Motion,
    ``row(t0, t1, motion)`` -> the CSV fields."""
    (out / "odometry").mkdir(parents=True, exist_ok=True)
    (out / "trajectories").mkdir(parents=True, exist_ok=True)
    final = out / "odometry" / f"{stream.id}.csv"
    partial = final.with_name(final.name + ".partial")
    motions: list[Motion] = []
    n = len(stream)
    prev = stream.read(0)
    with open(partial, "w", newline="") as fh:
        w = csv.writer(fh, lineterminator="\n")
        w.writerow(columns)
        for i in range(1, n):
            cur = stream.read(i)
            t0, t1 = float(stream.stamps[i - 1]), float(stream.stamps[i])
            m = estimate(prev, cur, t0, t1)
            motions.append(m)
            w.writerow(row(t0, t1, m))
            if i % 50 == 0:
                fh.flush()
            prev = cur
            if progress is not None:
                progress(i, n - 1)
    os.replace(partial, final)
    return motions


def run_sonar_odometry(dataset: str | Path, out: str | Path, method: str = "lk-rigid", sensor: str | None = None,
                       altitude: float | None = None, progress: Callable[[int, int], None] | None = None) -> dict:
    """Sonar odometry over a dataset: ``odometry/<sonar>.csv`` (one row per frame pair) and
    ``trajectories/<sonar>.tum``.  Returns a summary (pairs, valid, paths)."""
    from .sonar.odometry import make_estimator

    ds = dataset if isinstance(dataset, Dataset) else Dataset(dataset)
    s = _pick_sensor(ds, "fls", sensor, "forward-looking sonar")
    est = make_estimator(method, s.geometry)
    alt_at = _altitude_series(ds, altitude)
    lever_z = float(s.T_body_sensor[2, 3])  # the sonar sits this far below (+) the body origin
    out = Path(out)
    (out / "odometry").mkdir(parents=True, exist_ok=True)
    write_yaml(out / "odometry" / f"{s.id}.config.yaml", {"method": method, "sensor": s.id, "dataset": str(ds.path),
                                                           "altitude": "nav/altitude.csv" if altitude is None else altitude})

    motions = _stream_pairs(s, out, SONAR_COLUMNS,
                            lambda a, b, t0, t1: est.estimate(a, b, t0, t1, 0.5 * (alt_at(t0) + alt_at(t1)) + lever_z),
                            lambda t0, t1, m: sonar_row(m), progress)
    final = out / "odometry" / f"{s.id}.csv"
    traj = integrate(motions, float(s.stamps[0]))
    write_tum(out / "trajectories" / f"{s.id}.tum", traj)
    valid = sum(m.valid for m in motions)
    return {"pairs": len(motions), "valid": valid, "csv": final, "tum": out / "trajectories" / f"{s.id}.tum",
            "sensor": s.id, "trajectory": traj}


def run_camera_odometry(dataset: str | Path, out: str | Path, camera: str | None = None, method: str = "auto",
                        altitude: float | None = None, progress: Callable[[int, int], None] | None = None) -> dict:
    """Camera odometry over a dataset: ``odometry/<camera>.csv`` and a trajectory.  When any accepted
    step has no metric scale (essential matrix), the trajectory is ``<camera>.unscaled.tum``: its
    translations are directions, never metres."""
    from .camera.odometry import CameraOdometry
    from .io.files import read_image

    ds = dataset if isinstance(dataset, Dataset) else Dataset(dataset)
    s = _pick_sensor(ds, "camera", camera, "camera")
    mask = read_image(s.static_mask, 0) if s.static_mask is not None else None
    est = CameraOdometry(s.calibration, s.T_body_sensor, method, static_mask=mask)
    alt_at = _altitude_series(ds, altitude) if method != "essential" else (lambda t: float("nan"))
    out = Path(out)

    motions = _stream_pairs(s, out, CAMERA_COLUMNS,
                            lambda a, b, t0, t1: est.estimate(a, b, t0, t1, 0.5 * (alt_at(t0) + alt_at(t1))),
                            lambda t0, t1, m: camera_row(m), progress)
    final = out / "odometry" / f"{s.id}.csv"
    unscaled = any(m.valid and not m.scale_known for m in motions)
    traj = integrate(motions, float(s.stamps[0]))
    tum = out / "trajectories" / f"{s.id}{'.unscaled' if unscaled else ''}.tum"
    write_tum(tum, traj)
    return {"pairs": len(motions), "valid": sum(m.valid for m in motions), "csv": final, "tum": tum,
            "scale_known": not unscaled, "trajectory": traj, "sensor": s.id}
