"""Loops over datasets and the files they produce; no algorithm lives here.

Results stream to ``<file>.partial`` while a run goes and are renamed when it ends, so an interrupted
run never leaves a file that looks whole, and the rows already computed are kept in the partial file.
"""

from __future__ import annotations

from pathlib import Path
from typing import Callable

import numpy as np

from .core.errors import ConfigError, DatasetError
from .core.geometry import euler_zyx_to_matrix, matrix_to_euler_zyx, rot_z, se3, up_to_tilt, wrap_angle
from .core.types import Motion, Trajectory
from .io.dataset import Dataset
from .io.files import StreamedFile, write_yaml
from .io.odometry import CAMERA_COLUMNS, SONAR_COLUMNS, camera_row, sonar_row
from .io.tum import format_tum, read_tum, write_tum



#: share of the way each step's integrated roll and pitch go toward the ice-plane tilt a camera motion
#: measured (``extra["ice_up"]``): a complementary filter of about 1 / TILT_GAIN frames' time constant
TILT_GAIN = 0.1


def integrate(motions: list[Motion], t_first: float, hold_velocity: bool = True, tilt_gain: float = TILT_GAIN) -> Trajectory:
    """Chain relative motions into poses starting at the identity.  A rejected motion is bridged by
    the last valid velocity (``hold_velocity``) or by no motion; it is never integrated as measured.
    Where a motion measured the body's tilt against the ice plane (``extra["ice_up"]``: the plane's
    normal, toward the ice, in the body at t1), the pose's roll and pitch move ``tilt_gain`` of the way
    toward it (the heading stays): the relative rotations' errors no longer add up in roll and pitch,
    where a camera over rough ice drifts by degrees a minute.  With ``tilt_gain`` > 0 the heading
    advances by each motion's own yaw, as for a level vehicle: the tilt the filter holds is against the
    ice, and under sloping ice a level vehicle turning about its own vertical would otherwise be turned
    about the slope's normal (the yaw-only missions' up camera, multi-year ice seed 1, max accumulated
    yaw: 0.570 % of the rotation before, 0.348 with this, 0.342 with the filter off and roll and pitch
    left to drift)."""
    poses = [np.eye(4)]
    stamps = [t_first]
    last_v = None  # (T, dt) of the last valid motion
    heading = 0.0
    for m in motions:
        dt = m.t1 - m.t0
        if m.valid:
            T = m.T
            last_v = (m.T, dt)
        elif hold_velocity and last_v is not None and last_v[1] > 0:
            T0, dt0 = last_v
            yaw = matrix_to_euler_zyx(T0[:3, :3])[0] * dt / dt0
            T = se3(rot_z(yaw), T0[:3, 3] * dt / dt0)
        else:
            T = np.eye(4)
        P = poses[-1] @ T
        if tilt_gain > 0:
            _, pitch, roll = matrix_to_euler_zyx(P)
            heading += float(matrix_to_euler_zyx(T[:3, :3])[0])
            up = m.extra.get("ice_up") if m.valid else None
            if up is not None:
                r_m, p_m = up_to_tilt(up)
                pitch, roll = pitch + tilt_gain * (p_m - pitch), roll + tilt_gain * float(wrap_angle(r_m - roll))
            P[:3, :3] = euler_zyx_to_matrix(heading, pitch, roll)
        poses.append(P)
        stamps.append(m.t1)
    return Trajectory(stamps, poses)


def odometry_trajectory(out: Path, sensor_id: str, motions: list[Motion], t_first: float):
    """Chain one sensor's motions into ``trajectories/<sensor>.tum`` -> (trajectory, path, scale_known).
    When any accepted step has no metric scale (essential matrix) the file is ``<sensor>.unscaled.tum``:
    its translations are directions, never metres."""
    scale_known = not any(m.valid and not m.scale_known for m in motions)
    traj = integrate(motions, t_first)
    tum = Path(out) / "trajectories" / f"{sensor_id}{'' if scale_known else '.unscaled'}.tum"
    tum.parent.mkdir(parents=True, exist_ok=True)
    write_tum(tum, traj)
    return traj, tum, scale_known


#: where the altitude to the ice comes from (``RunConfig.altitude_source``, ``--altitude-from``)
ALTITUDE_SOURCES = ("auto", "nav", "sonar", "fixed")


def _altitude_series(ds: Dataset, default: float | None, required: bool = True, source: str = "auto",
                     progress: Callable[..., None] | None = None):
    """Altitude to the ice at time t, from ``source``: ``nav`` (nav/altitude.csv), ``fixed`` (``default``),
    ``sonar`` (the sonar's near edge, :mod:`icenav.sonar.altitude`), or ``auto``: nav/altitude.csv when
    the dataset has one, else ``default`` when given, else the sonar.  An error naming what is missing
    when there is none (or None when not ``required``).  ``progress(done, total, status)``: the sonar's
    frames read for it."""
    if source not in ALTITUDE_SOURCES:
        raise ConfigError(f"altitude source {source!r}: expected one of {', '.join(ALTITUDE_SOURCES)}")
    nav = ds.nav("altitude")
    if source in ("auto", "nav") and nav is not None and len(nav["t"]) >= 1:
        return Series(nav["t"], nav["altitude"], "nav/altitude.csv")
    if source == "nav":
        raise DatasetError(ds.path / "nav" / "altitude.csv", "missing (altitude source: nav)")
    if source in ("auto", "fixed") and default is not None:
        return Series([0.0], [float(default)], f"fixed {float(default):g} m")
    if source == "fixed":
        raise ConfigError("altitude source fixed: no altitude given")
    sonars = [s for s in ds.sensors.values() if s.type == "fls"]
    if sonars:
        return sonar_altitude_series(ds, sonars[0], progress=progress)
    if not required:
        return None
    what = "no sonar to take it from" if source == "sonar" else "no --altitude given and no sonar to take it from"
    raise DatasetError(ds.path / "nav" / "altitude.csv", f"missing, {what}")


#: (dataset, sensor, frames, params) -> Series: each dive's sonar read once per process (the last few
#: dives: a Dask worker runs many)
_SONAR_ALTITUDES: dict = {}
_SONAR_ALTITUDES_KEPT = 4


def sonar_altitude_series(ds: Dataset, sensor, params=None, progress: Callable[..., None] | None = None) -> "Series":
    """The body's altitude below the ice from a sonar stream's near edge (:func:`icenav.sonar.altitude.edge_altitudes`),
    read once per process and dataset; a DatasetError naming the stream when too few of its frames show the ice."""
    from .sonar.altitude import EdgeAltitudeParams, edge_altitudes

    p = params or EdgeAltitudeParams()
    key = (str(ds.path), sensor.id, len(sensor.stamps), repr(p))
    hit = _SONAR_ALTITUDES.get(key)
    if hit is None:
        def frames():
            n = len(sensor.stamps)
            for i, t in enumerate(sensor.stamps):
                try:
                    yield float(t), sensor.read(i)
                except DatasetError:
                    yield float(t), None  # an unreadable frame shows no edge; its pair is rejected anyway
                if progress is not None and ((i + 1) % 50 == 0 or i + 1 == n):
                    progress(i + 1, n, "altitude from the sonar's near edge")

        t, alt, n = edge_altitudes(frames(), sensor.geometry, float(sensor.T_body_sensor[2, 3]), p)
        if len(t) == 0 or len(t) < p.min_share * n:
            raise DatasetError(ds.path / sensor.id, f"no altitude from the sonar: only {len(t)} of {n} frames show the "
                                                    "ice's near edge (give --altitude, or an altimeter's nav/altitude.csv)")
        hit = _SONAR_ALTITUDES[key] = Series(t, alt, f"sonar {sensor.id} near edge ({len(t)} of {n} frames)")
        while len(_SONAR_ALTITUDES) > _SONAR_ALTITUDES_KEPT:
            _SONAR_ALTITUDES.pop(next(iter(_SONAR_ALTITUDES)))
    return hit


#: the run folder's record of the altitude its odometry used (``write_altitude``)
ALTITUDE_TABLE = "altitude.csv"


def write_altitude(out: str | Path, series: "Series") -> Path:
    """``<out>/altitude.csv`` (t, altitude, source): the altitude to the ice the run's odometry used,
    whatever its source, for the report and for whoever checks the run later."""
    from .io.tables import write_csv

    path = Path(out) / ALTITUDE_TABLE
    path.parent.mkdir(parents=True, exist_ok=True)
    write_csv(path, ["t", "altitude", "source"], ([t, v, series.source] for t, v in zip(series.t, series.v)))
    return path


class Series:
    """A nav series as a function of time (linear between samples, held beyond); picklable.
    ``source``: where its values came from (for the run's records)."""

    def __init__(self, t, v, source: str = ""):
        self.t, self.v = np.asarray(t, float), np.asarray(v, float)
        self.source = source

    def __call__(self, t: float) -> float:
        return float(np.interp(t, self.t, self.v))


def _pick_sensor(ds: Dataset, kind: str, sensor_id: str | None, what: str):
    found = [s for s in ds.sensors.values() if s.type == kind and (sensor_id is None or s.id == sensor_id)]
    if not found:
        raise DatasetError(ds.path / "dataset.yaml", f"no {what}{f' {sensor_id!r}' if sensor_id else ''} in this dataset")
    return found[0]


def up_looking(sensor) -> bool:
    """The camera's optical axis (its z) points up, body -z, within 30 deg."""
    return float(-sensor.T_body_sensor[2, 2]) > np.cos(np.radians(30))


def pick_camera(ds: Dataset, sensor_id: str | None = None):
    """The camera ``sensor_id``, else the dataset's first up-looking camera, else its first camera: the
    one ``icenav run``, ``icenav odometry camera`` and ``icenav map`` take when none is named (the
    plane model is best posed looking up at the ice)."""
    if sensor_id is None:
        up = [s for s in ds.sensors.values() if s.type == "camera" and up_looking(s)]
        if up:
            return up[0]
    return _pick_sensor(ds, "camera", sensor_id, "camera")


class _FrameSubset:
    """Frames ``indices`` of a stream, numbered 0.. (a :class:`SensorStream` ``source``): reading frame
    ``j`` reads the stream's frame ``indices[j]``, and an error names that frame's file."""

    def __init__(self, stream, indices: np.ndarray):
        self.stream, self.indices = stream, np.asarray(indices)

    def path(self, j: int) -> Path:
        return self.stream.frame_path(int(self.indices[j]))

    def read(self, j: int) -> np.ndarray:
        return self.stream.read(int(self.indices[j]))


#: what a sonar pair is spaced for when the pairing rate is "auto": the steps the estimators are tuned on,
#: with margin (the reference missions pair 0.25 m at 0.5 m/s and 2 Hz, and turn 1 deg per pair at 5 deg/s
#: and 5 Hz: both keep every frame)
PAIR_STEP_M, PAIR_TURN_DEG = 0.2, 0.8
#: Hz: "auto" never pairs frames further apart than 1 / this (a hovering or still vehicle)
PAIR_MIN_RATE = 0.5


def auto_pair_rate(sensor, motion: Callable[[int, int], Motion], samples: int = 24) -> float | None:
    """Hz at which this dive's pairs move ``PAIR_STEP_M`` or turn ``PAIR_TURN_DEG``, whichever needs the
    higher rate, and at least ``PAIR_MIN_RATE``: the median speed and turn rate of ``samples`` pairs of
    consecutive frames spread evenly over the stream (``motion(i, i + 1)``); None when fewer than 5 of
    them are valid.  One rate for the whole dive (a dive that hovers half the time and cruises the other
    half gets the one its median pair asks for)."""
    n = len(sensor.stamps)
    if n < 2:
        return None
    speed, turn = [], []
    for i in sorted(set(np.linspace(0, n - 2, min(samples, n - 1)).round().astype(int))):
        m = motion(int(i), int(i) + 1)
        dt = float(sensor.stamps[i + 1] - sensor.stamps[i])
        if m.valid and dt > 0:
            speed.append(np.hypot(m.T[0, 3], m.T[1, 3]) / dt)
            turn.append(abs(np.degrees(np.arctan2(m.T[1, 0], m.T[0, 0]))) / dt)
    if len(speed) < 5:
        return None
    return float(max(np.median(speed) / PAIR_STEP_M, np.median(turn) / PAIR_TURN_DEG, PAIR_MIN_RATE))


def sonar_odometry_frames(sensor, max_rate: float | None):
    """The sonar stream as its odometry pairs it: the frames taken at most ``max_rate`` Hz
    (:func:`~icenav.sonar.odometry.base.frames_at_most`), a stream of its own with those frames' stamps
    (the sensor itself when every frame is taken)."""
    from dataclasses import replace

    from .sonar.odometry.base import frames_at_most

    keep = frames_at_most(sensor.stamps, max_rate)
    if len(keep) == len(sensor.stamps):
        return sensor
    return replace(sensor, stamps=np.asarray(sensor.stamps)[keep], source=_FrameSubset(sensor, keep))


def pair_rate(sensor, max_rate, motion: Callable[[int, int], Motion]) -> float:
    """``max_rate`` as a number: "auto" is :func:`auto_pair_rate` (2.5 Hz when it cannot tell)."""
    if max_rate != "auto":
        return float(max_rate or 0.0)
    rate = auto_pair_rate(sensor, motion)
    return round(rate, 3) if rate is not None else 2.5


def frame_number(stream, i: int) -> int:
    """The dataset's number of frame ``i`` of ``stream`` (a stream of the frames an odometry takes,
    :func:`sonar_odometry_frames`, numbers them anew)."""
    return int(stream.source.indices[i]) if isinstance(stream.source, _FrameSubset) else int(i)


def read_frame(sensor, i: int):
    """(image, "") or (None, why): a frame that cannot be read is a rejected frame, not a failed run."""
    from .core.errors import FileFormatError

    try:
        return sensor.read(i), ""
    except FileFormatError as e:
        return None, e.problem


def unreadable_pair(stream, t0: float, t1: float, frames) -> Motion | None:
    """The rejected motion of a frame pair of ``stream`` when one of its ``frames`` ((index, image, why)
    twice, as ``read_frame`` gives them) could not be read, "frame N: why" (N the dataset's frame
    number); None when both were read."""
    bad = next(((i, why) for i, img, why in frames if img is None), None)
    if bad is None:
        return None
    why = f"frame {frame_number(stream, bad[0])}: {bad[1]}"
    if stream.type == "fls":
        from .sonar.odometry.tracks import reject

        return reject(t0, t1, why)
    from .camera.odometry import rejected

    return rejected(t0, t1, why)


def _stream_pairs(stream, out: Path, columns: list[str], estimate, row, progress) -> list[Motion]:
    """Estimate every consecutive frame pair of ``stream`` and stream one CSV row per pair to
    ``odometry/<sensor>.csv.partial`` (renamed when done).  ``estimate(img0, img1, t0, t1, index of img0)`` -> Motion,
    ``row(t0, t1, motion)`` -> the CSV fields.  A frame that cannot be read makes its pairs rejected
    ones, "frame N: why" (N the dataset's frame number)."""
    (out / "odometry").mkdir(parents=True, exist_ok=True)
    (out / "trajectories").mkdir(parents=True, exist_ok=True)
    table = StreamedFile(out / "odometry" / f"{stream.id}.csv", columns)
    motions: list[Motion] = []
    n = len(stream)
    prev = (0, *read_frame(stream, 0)) if n else None
    for i in range(1, n):
        cur = (i, *read_frame(stream, i))
        t0, t1 = float(stream.stamps[i - 1]), float(stream.stamps[i])
        m = unreadable_pair(stream, t0, t1, (prev, cur))
        if m is None:
            m = estimate(prev[1], cur[1], t0, t1, i - 1)
        motions.append(m)
        table.writerow(row(t0, t1, m))
        if i % 50 == 0:
            table.flush()
        prev = cur
        if progress is not None:
            progress(i, n - 1)
    table.close()
    return motions


def sonar_estimator(sensor, method: str = "lk-rigid", params: dict | None = None):
    """The sonar motion estimator ``method`` for a dataset's sonar stream, with ``params``."""
    from .sonar.odometry import make_estimator

    return make_estimator(method, sensor.geometry, **(params or {}))


def camera_estimator(sensor, method: str = "auto", params: dict | None = None):
    """``CameraOdometry`` for a dataset's camera stream (its calibration, mounting and static mask)."""
    from .camera.odometry import CameraOdometry
    from .io.files import read_image

    mask = read_image(sensor.static_mask, 0) if sensor.static_mask is not None else None
    return CameraOdometry(sensor.calibration, sensor.T_body_sensor, method, static_mask=mask, **(params or {}))


def _write_odometry_config(out: Path, sensor_id: str, method: str, ds: Dataset, altitude: str, params, est,
                           frames: dict | None = None) -> None:
    """``odometry/<sensor>.config.yaml``: how the table was made (``altitude``: where the altitude came
    from; ``frames``: which of the stream's frames were paired), the parameters as given and
    (``parameters``) every parameter the estimator ran with, defaults and automatic ones resolved."""
    write_yaml(out / "odometry" / f"{sensor_id}.config.yaml",
               {"method": method, "sensor": sensor_id, "dataset": str(ds.path), "altitude": altitude,
                **({"frames": frames} if frames else {}), **dict(params or {}), "parameters": est.parameters()})


def odometry_out_of_date(out: str | Path, sensor_id: str, est, frames: dict | None = None) -> str | None:
    """Why ``out``'s odometry table of ``sensor_id`` is not what ``est`` would write now (missing, no
    recorded parameters, which parameters differ, or, given ``frames`` (:func:`sonar_pairing`), other
    frames paired), or None when it is: a cached table made by an older default is not mistaken for the
    current one.  A table from before the frames were recorded paired every frame it has rows for."""
    from .io.files import plain, read_yaml

    out = Path(out)
    table, meta = out / "odometry" / f"{sensor_id}.csv", out / "odometry" / f"{sensor_id}.config.yaml"
    if not table.is_file() or not meta.is_file():
        return "no table"
    recorded = read_yaml(meta)
    saved = recorded.get("parameters")
    if saved is None:
        return "made before its parameters were recorded"
    def flat(d: dict, prefix: str = "") -> dict:  # nested groups (the sonar's prep, fit) as "prep.blur_sigma"
        out = {}
        for k, v in d.items():
            out.update(flat(v, f"{prefix}{k}.") if isinstance(v, dict) else {prefix + k: v})
        return out

    a, b = flat(saved), flat(plain(est.parameters()))
    diff = sorted(k for k in a.keys() | b.keys() if a.get(k) != b.get(k))
    if diff:
        return f"parameters changed: {', '.join(diff)}"
    if frames is not None:
        had = recorded.get("frames") or {}
        with open(table) as f:
            taken = had.get("taken", sum(1 for _ in f))  # rows + 1 header line = pairs + 1 = frames
        if taken != frames["taken"] or ("max_rate" in had and not np.isclose(had["max_rate"], frames["max_rate"])):
            def what(n, r=None):
                return f"{n} frames" + ("" if r is None else f" at most {r:g} Hz" if r else " (every frame)")
            return f"frames paired changed: {what(taken, had.get('max_rate'))}, now {what(frames['taken'], frames['max_rate'])}"
    return None


def run_sonar_odometry(dataset: str | Path, out: str | Path, method: str = "lk-rigid", sensor: str | None = None,
                       altitude: float | None = None, progress: Callable[..., None] | None = None,
                       params: dict | None = None, altitude_from: str = "auto", max_rate: float | None = None) -> dict:
    """Sonar odometry over a dataset: ``odometry/<sonar>.csv`` (one row per frame pair) and
    ``trajectories/<sonar>.tum``.  ``params``: the estimator's own parameters (e.g. ``LKRigidParams``,
    prep and fit fields included); ``altitude_from``: where the altitude comes from (``_altitude_series``);
    ``max_rate``: Hz, frames are paired at most this often (:func:`sonar_odometry_frames`; "auto": from
    the dive's own speed, :func:`auto_pair_rate`; None: the run config's default; 0: every frame).  Returns a summary (pairs, valid, paths, the altitude's
    source, ``frames``: max_rate, taken, of the stream's)."""
    ds = dataset if isinstance(dataset, Dataset) else Dataset(dataset)
    full, est, alt_at, estimate = _sonar_setup(ds, method, sensor, altitude, params, altitude_from, progress)
    frames, s = _sonar_pairing(full, max_rate, estimate)
    out = Path(out)
    (out / "odometry").mkdir(parents=True, exist_ok=True)
    _write_odometry_config(out, s.id, method, ds, alt_at.source, params, est, frames=frames)
    write_altitude(out, alt_at)

    motions = _stream_pairs(s, out, SONAR_COLUMNS, lambda a, b, t0, t1, i: estimate(a, b, t0, t1),
                            lambda t0, t1, m: sonar_row(m), progress)
    final = out / "odometry" / f"{s.id}.csv"
    traj, tum, _ = odometry_trajectory(out, s.id, motions, float(s.stamps[0]))
    valid = sum(m.valid for m in motions)
    return {"pairs": len(motions), "valid": valid, "csv": final, "tum": tum, "sensor": s.id, "trajectory": traj,
            "altitude": alt_at.source, "frames": frames}


def _sonar_setup(ds: Dataset, method: str, sensor: str | None, altitude: float | None, params: dict | None,
                 altitude_from: str, progress=None):
    """The sonar stream, its estimator, the altitude series and ``estimate(img0, img1, t0, t1)`` at the
    pair's altitude (the sonar's own height, its lever arm added)."""
    full = _pick_sensor(ds, "fls", sensor, "forward-looking sonar")
    est = sonar_estimator(full, method, params)
    alt_at = _altitude_series(ds, altitude, source=altitude_from, progress=progress)
    lever_z = float(full.T_body_sensor[2, 3])  # the sonar sits this far below (+) the body origin

    def estimate(a, b, t0: float, t1: float) -> Motion:
        return est.estimate(a, b, t0, t1, 0.5 * (alt_at(t0) + alt_at(t1)) + lever_z)

    return full, est, alt_at, estimate


def _sonar_pairing(full, max_rate, estimate) -> tuple[dict, object]:
    """``frames`` (max_rate, auto, taken, of) and the stream of the frames taken, for ``max_rate`` as
    :func:`run_sonar_odometry` takes it (None: the run config's default)."""
    from .config import SonarOdometryConfig

    def motion(i: int, j: int) -> Motion:
        t0, t1 = float(full.stamps[i]), float(full.stamps[j])
        a, b = (i, *read_frame(full, i)), (j, *read_frame(full, j))
        bad = unreadable_pair(full, t0, t1, (a, b))
        return bad if bad is not None else estimate(a[1], b[1], t0, t1)

    asked = SonarOdometryConfig().max_rate if max_rate is None else max_rate
    rate = pair_rate(full, asked, motion)
    s = sonar_odometry_frames(full, rate)
    return {"max_rate": rate, "auto": asked == "auto", "taken": len(s), "of": len(full)}, s


def sonar_pairing(dataset: str | Path | Dataset, method: str = "lk-rigid", sensor: str | None = None,
                  altitude: float | None = None, params: dict | None = None, altitude_from: str = "auto",
                  max_rate: float | str | None = None) -> dict:
    """The frames :func:`run_sonar_odometry` would pair with these arguments (max_rate, auto, taken,
    of), without running it: "auto" estimates its ~24 sample pairs (about a second)."""
    ds = dataset if isinstance(dataset, Dataset) else Dataset(dataset)
    full, _, _, estimate = _sonar_setup(ds, method, sensor, altitude, params, altitude_from)
    return _sonar_pairing(full, max_rate, estimate)[0]


def loops_table(run: str | Path, sensor_id: str) -> Path:
    """Where a run keeps its sonar's loop closures (``loops/<sonar>.csv``, the odometry table's columns:
    one row per candidate pair of frames, rejected ones with their reason)."""
    return Path(run) / "loops" / f"{sensor_id}.csv"


def find_sonar_loops(dataset: str | Path, run: str | Path, sensor: str | None = None, params=None,
                     altitude: float | None = None, progress: Callable[..., None] | None = None,
                     method: str | None = None, estimator_params: dict | None = None, altitude_from: str = "auto") -> dict:
    """Loop closures of a run's sonar (:mod:`icenav.sonar.loops`): revisits found on the sonar's own
    trajectory (its odometry table, rejected pairs bridged as ``integrate`` does), each registered by
    phase correlation and then the estimator that made the table (its method and parameters from
    ``odometry/<sonar>.config.yaml``, or ``method`` and ``estimator_params`` as given), and checked
    against the dead reckoning.  Writes ``loops/<sonar>.csv`` and ``loops/<sonar>.config.yaml``;
    returns a summary (candidates, valid, path)."""
    from .io.files import read_yaml
    from .io.odometry import read_sonar_odometry
    from .sonar.loops import LoopParams, check_loop, drift_sd, loop_candidates, register

    ds = dataset if isinstance(dataset, Dataset) else Dataset(dataset)
    s = _pick_sensor(ds, "fls", sensor, "forward-looking sonar")
    run = Path(run)
    table, meta = run / "odometry" / f"{s.id}.csv", run / "odometry" / f"{s.id}.config.yaml"
    if not table.is_file():
        raise DatasetError(table, "missing: run `icenav odometry sonar` first (loops are found on its trajectory)")
    made = read_yaml(meta) if meta.is_file() else {}
    method = method or made.get("method", "lk-rigid")
    given = estimator_params if estimator_params is not None else {
        k: v for k, v in made.items() if k not in ("method", "sensor", "dataset", "altitude", "frames", "parameters")}
    p = params if isinstance(params, LoopParams) else LoopParams(**(params or {}))
    motions = read_sonar_odometry(table)
    traj = integrate(motions, float(s.stamps[0]))
    frame_of = {round(float(t), 6): k for k, t in enumerate(s.stamps)}
    idx = [frame_of.get(round(float(t), 6)) for t in traj.stamps]
    if any(k is None for k in idx):
        raise DatasetError(table, f"its stamps are not {s.id}'s frame stamps: made from another dataset?")
    cands = loop_candidates(traj.stamps, traj.poses, p)
    est = sonar_estimator(s, method, given)
    coarse = sonar_estimator(s, "phase-correlation") if method != "phase-correlation" else None
    alt_at = _altitude_series(ds, altitude, source=altitude_from, progress=progress)
    lever_z = float(s.T_body_sensor[2, 3])
    out = StreamedFile(loops_table(run, s.id), SONAR_COLUMNS)
    write_yaml(run / "loops" / f"{s.id}.config.yaml", {"sensor": s.id, "dataset": str(ds.path), "odometry": str(table.relative_to(run)),
                                                       "method": method, **given, "loops": p.to_dict()})
    valid = 0
    for n, (a, b) in enumerate(cands, 1):
        t0, t1 = float(traj.stamps[a]), float(traj.stamps[b])
        pred = np.linalg.inv(traj.poses[a]) @ traj.poses[b]
        m = register(est, coarse, s.read(idx[a]), s.read(idx[b]), t0, t1, 0.5 * (alt_at(t0) + alt_at(t1)) + lever_z, pred)
        m = check_loop(m, pred, drift_sd(traj.poses, a, b, p), p)
        valid += m.valid
        out.writerow(sonar_row(m))
        if progress is not None:
            progress(n, len(cands))
    path = out.close()
    return {"candidates": len(cands), "valid": valid, "csv": path, "sensor": s.id}


def run_camera_odometry(dataset: str | Path, out: str | Path, camera: str | None = None, method: str = "auto",
                        altitude: float | None = None, progress: Callable[..., None] | None = None,
                        params: dict | None = None, altitude_from: str = "auto") -> dict:
    """Camera odometry over a dataset: ``odometry/<camera>.csv`` and a trajectory.  When any accepted
    step has no metric scale (essential matrix), the trajectory is ``<camera>.unscaled.tum``: its
    translations are directions, never metres.  ``params`` are ``CameraOdometryParams`` (as
    ``CameraOdometryConfig.params()`` gives them), so this and ``icenav run`` estimate alike;
    ``altitude_from``: where the altitude comes from (``_altitude_series``; the essential matrix needs none)."""
    ds = dataset if isinstance(dataset, Dataset) else Dataset(dataset)
    s = pick_camera(ds, camera)
    est = camera_estimator(s, method, params)
    alt_at = _altitude_series(ds, altitude, source=altitude_from, progress=progress) if method != "essential" else Series([0.0], [np.nan], "none")
    out = Path(out)
    (out / "odometry").mkdir(parents=True, exist_ok=True)
    _write_odometry_config(out, s.id, method, ds, alt_at.source, params, est)
    if method != "essential":
        write_altitude(out, alt_at)

    motions = _stream_pairs(s, out, CAMERA_COLUMNS,
                            lambda a, b, t0, t1, i: est.estimate(a, b, t0, t1, 0.5 * (alt_at(t0) + alt_at(t1)), index=i),
                            lambda t0, t1, m: camera_row(m), progress)
    final = out / "odometry" / f"{s.id}.csv"
    traj, tum, scale_known = odometry_trajectory(out, s.id, motions, float(s.stamps[0]))
    return {"pairs": len(motions), "valid": sum(m.valid for m in motions), "csv": final, "tum": tum,
            "scale_known": scale_known, "trajectory": traj, "sensor": s.id, "altitude": alt_at.source}


FUSION_NODE_COLUMNS = ["t", "x", "y", "z", "roll", "pitch", "yaw", "sd_x", "sd_y", "sd_z", "sd_roll", "sd_pitch",
                       "sd_yaw", "sonar", "camera", "camera_scale"]


def fusion_node_row(node, sources: tuple[str, str, str]) -> list[str]:
    """One row of ``fusion/nodes.csv`` (``FUSION_NODE_COLUMNS``)."""
    from .fusion import node_sigmas

    yaw, pitch, roll = matrix_to_euler_zyx(node.T[:3, :3])
    return [f"{node.t:.9f}", *(f"{v:.6f}" for v in node.T[:3, 3]), f"{roll:.8f}", f"{pitch:.8f}", f"{yaw:.8f}",
            *(f"{v:.4g}" for v in node_sigmas(node)), *sources]


def _odometry_tables(run: Path) -> dict[str, list[Path]]:
    """The run's odometry CSVs by kind, told apart by their columns."""
    from .io.odometry import CAMERA_COLUMNS, SONAR_COLUMNS

    found: dict[str, list[Path]] = {"fls": [], "camera": []}
    for p in sorted((run / "odometry").glob("*.csv")):
        header = p.open().readline().strip().split(",")
        if all(c in header for c in CAMERA_COLUMNS if c != "covariance"):
            found["camera"].append(p)
        elif all(c in header for c in SONAR_COLUMNS):
            found["fls"].append(p)
    return found


def _choose(tables: list[Path], wanted: str | None, what: str, run: Path) -> Path | None:
    if wanted is not None:
        for p in tables:
            if p.stem == wanted:
                return p
        raise DatasetError(run / "odometry", f"no {what} odometry table {wanted}.csv (have: "
                                             f"{', '.join(p.name for p in tables) or 'none'})")
    if len(tables) > 1:
        raise DatasetError(run / "odometry", f"several {what} tables ({', '.join(p.name for p in tables)}): choose one")
    return tables[0] if tables else None


def _nav_series(ds: Dataset | None):
    from .fusion import NavSeries

    if ds is None:
        return NavSeries()

    def interp(name, unwrap=False):
        s = ds.nav(name)
        if s is None or len(s["t"]) == 0:
            return None
        t, v = s["t"], s[name]
        if unwrap:
            v = np.unwrap(v)
        return lambda q: float(np.interp(q, t, v))

    return NavSeries(depth=interp("depth"), heading=interp("heading", unwrap=True), altitude=interp("altitude"))


def run_fusion(run: str | Path, dataset: str | Path | None = None, cfg=None, sonar: str | None = None,
               camera: str | None = None, progress: Callable[[int, int], None] | None = None) -> dict:
    """Fuse the odometry tables of a run folder: ``trajectories/fused.tum`` and ``fusion/nodes.csv``
    (per node: pose, marginal standard deviations, what constrained it), streamed as nodes are final."""
    from .config import FusionConfig
    from .fusion import fuse
    from .io.files import read_yaml
    from .io.odometry import read_camera_odometry, read_sonar_odometry

    cfg = cfg or FusionConfig()
    run = Path(run)
    if not (run / "odometry").is_dir():
        raise DatasetError(run, "not a run folder: no odometry/ (run `icenav odometry sonar|camera` first)")
    tables = _odometry_tables(run)
    son_p = _choose(tables["fls"], sonar, "sonar", run)
    cam_p = _choose(tables["camera"], camera, "camera", run)
    if son_p is None and cam_p is None:
        raise DatasetError(run / "odometry", "no odometry tables to fuse")
    if dataset is None:
        for p in (son_p, cam_p):
            meta = p.with_name(p.stem + ".config.yaml") if p is not None else None
            if meta is not None and meta.exists():
                dataset = read_yaml(meta).get("dataset")
                break
    ds = Dataset(dataset, check_images=False) if dataset is not None and Path(dataset).exists() else None
    son = read_sonar_odometry(son_p) if son_p else []
    cam = read_camera_odometry(cam_p) if cam_p else []
    loops_p = loops_table(run, son_p.stem) if son_p is not None else None
    loops = read_sonar_odometry(loops_p) if cfg.loops and loops_p is not None and loops_p.is_file() else None
    (run / "fusion").mkdir(parents=True, exist_ok=True)
    (run / "trajectories").mkdir(parents=True, exist_ok=True)
    write_yaml(run / "fusion" / "config.yaml", {"fusion": cfg.model_dump(), "sonar": son_p and son_p.name,
                                                "camera": cam_p and cam_p.name, "dataset": ds and str(ds.path),
                                                "loops": str(loops_p) if loops is not None else None})
    nodes = StreamedFile(run / "fusion" / "nodes.csv", FUSION_NODE_COLUMNS)
    tum = StreamedFile(run / "trajectories" / "fused.tum")
    count = [0]

    def on_node(node, src):
        nodes.writerow(fusion_node_row(node, src))
        tum.write(format_tum(Trajectory([node.t], [node.T])))
        count[0] += 1
        if count[0] % 500 == 0:
            nodes.flush()
            tum.flush()

    res = fuse(son, cam, cfg, _nav_series(ds), on_node=on_node, progress=progress, loops=loops)
    nodes_final, tum_final = nodes.close(), tum.close()
    traj = read_tum(tum_final) if cfg.smoother == "fixed-lag" else res.trajectory
    summary = {"nodes": count[0], "seconds": round(res.seconds, 3), "nodes_per_s": round(count[0] / max(res.seconds, 1e-9), 1),
               "smoother": cfg.smoother, "dropped": dict(res.dropped), "iterations": res.iterations, "loops": res.loops,
               **res.adaptation_summary()}
    write_yaml(run / "fusion" / "summary.yaml", summary)
    return {**summary, "tum": tum_final, "nodes_csv": nodes_final, "trajectory": traj, "dataset": ds}
