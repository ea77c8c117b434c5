"""A simulated mission from configuration to dataset folder: world, trajectory, sensors, truth.

:func:`build` makes the pieces (no I/O); :func:`simulate` renders every sensor sample in time order
and writes the dataset through :class:`~icenav.io.dataset.DatasetWriter`, reporting progress through a
callback.  The dataset appears under its final name only when it is complete.
"""

from __future__ import annotations

import json
import os
from dataclasses import dataclass
from pathlib import Path
from typing import Callable

import numpy as np

from ..config import SimulationConfig
from ..core.errors import ConfigError
from ..core.geometry import wrap_angle
from ..core.lens import CameraIntrinsics
from ..core.threads import single_threaded_children
from ..core.types import Trajectory
from ..io.dataset import DatasetWriter, frame_file
from ..io.files import write_yaml
from ..io.tables import write_csv
from ..io.tum import write_tum
from ..sonar.geometry import SonarGeometry
from .anomalies import KINDS, Anomaly, place_along, place_ring
from .camera import CameraRenderer, CameraSpec, Optics
from .ice import ICE_PROPS, ICE_TYPES
from .noise import salt_of
from .provenance import PROVENANCE, out_of_date, provenance, sensor_ids
from .sonar import SonarRenderer, SonarSpec
from .trajectories import DenseTrajectory, Event, TrajectoryParams, generate, sensor_times
from .world import IceWorld


@dataclass
class Mission:
    config: SimulationConfig
    world: IceWorld
    trajectory: DenseTrajectory
    cameras: list[CameraSpec]
    sonar: SonarSpec | None
    times: dict[str, np.ndarray]


def camera_spec(c) -> CameraSpec:
    K = CameraIntrinsics.from_fov(c.width, c.height, c.hfov_deg, c.distortion_model, c.distortion)
    exposure = c.exposure if c.exposure is not None else (1.6 if c.tilt_deg > 45 else 3.2)
    optics = Optics(lamp_power=c.lamp_power, exposure=exposure)
    return CameraSpec(c.id, K, np.radians(c.tilt_deg), tuple(c.position), c.structure, optics)


def sonar_spec(s) -> SonarSpec:
    if s.range_max <= s.range_min:
        raise ConfigError(f"sonar.range_max ({s.range_max}) must exceed sonar.range_min ({s.range_min})")
    g = SonarGeometry.blueview_p900_45(
        n_beams=s.n_beams, fov=np.radians(s.fov_deg), range_min=s.range_min, range_max=s.range_max,
        range_resolution=s.range_resolution, elevation_aperture=np.radians(s.elevation_aperture_deg),
        tilt=np.radians(s.tilt_deg), position=tuple(s.position))
    return SonarSpec(s.id, g, gain=s.gain, noise_floor=s.noise_floor)


def trajectory_params(cfg: SimulationConfig) -> TrajectoryParams:
    t = cfg.trajectory
    events = [Event(e.kind, e.start, e.duration, e.mode, e.depth, np.radians(e.pitch_deg), e.ramp) for e in t.events]
    return TrajectoryParams(
        kind=t.kind, distance=t.distance, angle=t.angle_deg, speed=t.speed, yaw_rate=t.yaw_rate_deg,
        altitude=t.altitude, radius=t.radius, leg=t.leg, spacing=t.spacing,
        roll_pitch_amplitude=t.roll_pitch_amplitude_deg, roll_pitch_period=t.roll_pitch_period,
        current=tuple(t.current), heading=t.heading_deg, events=events)


def view_path(dense: DenseTrajectory, cam: CameraSpec | None, altitude: float, step: float = 0.25) -> np.ndarray:
    """Where a camera looks on the (flat) ice along the trajectory: the footprint centre of an up
    camera, the upper middle of a forward camera's image (where its lamp-lit ice is)."""
    idx = np.unique(np.concatenate([np.arange(0, len(dense.t), max(1, int(step / 0.5 / 0.01))), [len(dense.t) - 1]]))
    xy = dense.xyz[idx, :2]
    if cam is None:
        return xy
    K = cam.intrinsics
    ray = K.pixel_rays(np.array([K.cx]), np.array([K.cy if cam.tilt > np.radians(45) else 0.3 * K.height]))[0]
    d_body = cam.R_body_cam @ ray
    if d_body[2] > -0.05:
        return xy
    reach = altitude / -d_body[2]
    yaw = dense.ypr[idx, 0]
    c, s = np.cos(yaw), np.sin(yaw)
    off = (np.asarray(cam.position)[:2] + reach * d_body[:2])
    return xy + np.column_stack([c * off[0] - s * off[1], s * off[0] + c * off[1]])


def _place_anomalies(cfg: SimulationConfig, dense: DenseTrajectory, cams: list[CameraSpec]) -> list[Anomaly]:
    w = cfg.world
    seed = salt_of(cfg.seed, "anomalies") & 0xFFFFFFFF
    paths = [view_path(dense, c, cfg.trajectory.altitude) for c in cams] or [view_path(dense, None, 0.0)]
    out: list[Anomaly] = []
    for k, path in enumerate(paths):
        L = float(np.linalg.norm(np.diff(path, axis=0), axis=1).sum())
        first = len(out) + 1
        if L < 4.0:  # in-place rotation: a ring the camera sweeps past
            radius = 0.8 if (cams and cams[k].tilt > np.radians(45)) else 6.0
            out += place_ring(path[0, 0], path[0, 1], radius, seed + k, len(KINDS), first)
            continue
        n = max(w.min_anomalies // len(paths), int(L / w.anomaly_spacing))
        n = max(1, min(n, int(L / 2.5)))
        out += place_along(path, seed + k, n, lateral=0.5, first_id=first)
    return out


def build(cfg: SimulationConfig) -> Mission:
    params = trajectory_params(cfg)
    dense = generate(params, cfg.world.ice_draft)
    cams = [camera_spec(c) for c in cfg.cameras]
    ids = [c.id for c in cams] + ([cfg.sonar.id] if cfg.sonar.enabled else [])
    if len(set(ids)) != len(ids):
        raise ConfigError(f"sensor ids must be unique, got {ids}")
    sonar = sonar_spec(cfg.sonar) if cfg.sonar.enabled else None
    anomalies = _place_anomalies(cfg, dense, cams)
    w = cfg.world
    world = IceWorld(w.ice, cfg.seed, anomalies, w.ice_draft, w.relief_scale, w.texture_scale, w.block)
    # one timing stream per sensor id, so adding or removing a sensor never moves another's stamps
    def rng(sensor_id):
        return np.random.default_rng(salt_of(cfg.seed, "timing", sensor_id) & 0xFFFFFFFF)

    times = {}
    for c in cfg.cameras:
        times[c.id] = sensor_times(dense.duration, c.rate, c.offset, c.jitter, rng(c.id))
    if sonar is not None:
        times[sonar.id] = sensor_times(dense.duration, cfg.sonar.rate, cfg.sonar.offset, cfg.sonar.jitter, rng(sonar.id))
    if not times:
        raise ConfigError("no sensors: give at least one camera or enable the sonar")
    return Mission(cfg, world, dense, cams, sonar, times)


ProgressFn = Callable[[int, int], None]


def simulate(cfg: SimulationConfig, out: str | Path, overwrite: bool = False, progress: ProgressFn | None = None,
             workers: int | None = None, sensors: list[str] | None = None) -> Path:
    """Render the mission and write the dataset folder; returns its path.

    ``workers`` processes render the frames (each builds the same world from ``cfg``; every frame
    depends only on its pose and index, so the bytes are the same for any number of workers).
    None: one per available core when the mission has at least :data:`PARALLEL_MIN_FRAMES` frames.
    ``sensors``: render only these (ids; None: all).  The world stays the whole configuration's (the
    anomalies are placed along the cameras' views), so their frames are byte for byte those of the
    whole mission; leaving a camera out of ``cfg`` instead would move the anomalies."""
    m = build(cfg)
    every = sensor_ids(cfg)
    chosen = every if sensors is None else list(sensors)
    unknown = [s for s in chosen if s not in every]
    if unknown or not chosen:
        raise ConfigError(f"sensors {chosen}: this mission has {every}")
    writer = DatasetWriter(out, overwrite=overwrite)
    try:
        return _write(m, writer, progress, workers, chosen)
    except BaseException:
        writer.abort()
        raise


def simulate_unless_current(cfg: SimulationConfig, out: str | Path, sensors: list[str] | None = None,
                            progress: ProgressFn | None = None, workers: int | None = None) -> str | None:
    """``simulate`` into ``out`` (replacing it) unless it already holds what that would make now
    (``provenance.out_of_date``); returns why it simulated, or None when the folder was kept."""
    why = out_of_date(out, cfg, sensors)
    if why is not None:
        simulate(cfg, out, overwrite=True, progress=progress, workers=workers, sensors=sensors)
    return why


PARALLEL_MIN_FRAMES = 400


def available_cores() -> int:
    try:
        return len(os.sched_getaffinity(0))
    except AttributeError:  # pragma: no cover - not Linux
        return os.cpu_count() or 1


def _renderers(m: Mission, sensors: list[str] | None = None) -> dict:
    """Sensor id -> (kind, renderer) of ``sensors`` (None: all); pure, so worker processes rebuild the
    same ones."""
    out: dict = {c.id: ("camera", CameraRenderer(m.world, c, seed=m.config.seed)) for c in m.cameras
                 if sensors is None or c.id in sensors}
    if m.sonar is not None and (sensors is None or m.sonar.id in sensors):
        out[m.sonar.id] = ("fls", SonarRenderer(m.world, m.sonar, seed=m.config.seed))
    return out


def _render(renderers: dict, job: tuple) -> tuple[np.ndarray, list | None]:
    """One sensor sample: its image, and for a camera its truth-label row."""
    t, sid, i, T, dropout, silent = job
    kind, r = renderers[sid]
    if kind == "camera":
        img, info = r.render(T, index=i, black=dropout)
        return img, [sid, i, t, info["ice_type"], info["anomaly_ids"], round(info["ice_fraction"], 4), int(dropout)]
    img, _ = r.render(T, index=i, no_returns=silent)
    return img, None


def _write(m: Mission, writer: DatasetWriter, progress: ProgressFn | None, workers: int | None,
           sensors: list[str]) -> Path:
    cfg, dense = m.config, m.trajectory
    renderers = _renderers(m, sensors)
    for sid, (kind, r) in renderers.items():
        if kind == "camera":
            spec = r.spec
            meta = spec.intrinsics.to_dict()
            meta["T_body_sensor"] = [[float(v) for v in row] for row in spec.T_body_sensor]
            meta["tilt"] = float(spec.tilt)
            extra = {"mask.png": r.mask} if r.mask is not None else {}
            if r.mask is not None:
                meta["static_mask"] = "mask.png"
            writer.add_sensor(sid, "camera", "calibration.yaml", meta, extra)
        else:
            meta = m.sonar.geometry.to_dict()
            meta["amplitude"] = "linear"
            meta["gain"] = float(m.sonar.gain)
            writer.add_sensor(sid, "fls", "sonar.yaml", meta)

    # every sample of every sensor, in time order
    order = sorted((float(t), sid, i) for sid, ts in m.times.items() if sid in renderers for i, t in enumerate(ts))
    stamps = np.array([o[0] for o in order])
    poses = dense.poses(stamps)
    dropout = dense.flags("camera-dropout", stamps)
    silent = dense.flags("sonar-no-returns", stamps)
    jobs = [(t, sid, i, T, bool(d), bool(s)) for (t, sid, i), T, d, s in zip(order, poses, dropout, silent)]
    n_workers = min(available_cores(), 8) if workers is None and len(jobs) >= PARALLEL_MIN_FRAMES else (workers or 1)
    if n_workers > 1:
        labels = _render_parallel(cfg, writer, jobs, n_workers, progress, sensors)
    else:
        labels = []
        for n, job in enumerate(jobs):
            img, label = _render(renderers, job)
            writer.add_frame(job[1], job[0], img)
            if label is not None:
                labels.append(label)
            if progress is not None:
                progress(n + 1, len(jobs))

    if cfg.nav.enabled:
        _write_nav(m, writer)
    _write_truth(m, writer, order, poses, labels, sensors)
    origin = None
    if cfg.world.origin_lat is not None and cfg.world.origin_lon is not None:
        origin = {"lat": cfg.world.origin_lat, "lon": cfg.world.origin_lon}
    return writer.commit(cfg.name, origin, {"generator": "icenav simulate"})


# --- rendering in worker processes ---------------------------------------------------------------

_worker: dict = {}


def _worker_start(config: dict, root: str, sensors: list[str]) -> None:
    import cv2

    cv2.setNumThreads(1)  # the workers fill the cores; OpenCV's own threads would only contend
    try:
        _worker["renderers"] = _renderers(build(SimulationConfig.model_validate(config)), sensors)
        _worker["root"] = Path(root)
    except Exception as e:  # an initializer that raises breaks the pool without saying why: say it with the first chunk
        _worker["error"] = f"{type(e).__name__}: {' '.join(str(e).split())}"


def _worker_chunk(chunk: list[tuple]) -> list[list | None]:
    from ..io.files import write_png

    if "error" in _worker:
        raise RuntimeError(f"a simulation worker could not start: {_worker['error']}")
    out = []
    for job in chunk:
        img, label = _render(_worker["renderers"], job)
        write_png(frame_file(_worker["root"], job[1], job[2]), img)
        out.append(label)
    return out


def _render_parallel(cfg: SimulationConfig, writer: DatasetWriter, jobs: list[tuple], n_workers: int,
                     progress: ProgressFn | None, sensors: list[str]) -> list[list]:
    """Frames rendered in time-contiguous chunks by ``n_workers`` processes (spawned: the caller
    may run threads, a progress bar's, that a fork would copy mid-lock), recorded in time order."""
    import multiprocessing as mp
    from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait
    from concurrent.futures.process import BrokenProcessPool

    size = int(np.clip(len(jobs) // (n_workers * 8), 8, 64))
    chunks = [jobs[k:k + size] for k in range(0, len(jobs), size)]
    results: list = [None] * len(chunks)
    # workers start as chunks are submitted; they must find one BLAS thread each in their environment
    with single_threaded_children():
        pool = ProcessPoolExecutor(n_workers, mp_context=mp.get_context("spawn"), initializer=_worker_start,
                                   initargs=(cfg.model_dump(mode="json"), str(writer.tmp), sensors))
        try:
            pending = {pool.submit(_worker_chunk, c): k for k, c in enumerate(chunks)}
            done_frames = 0
            while pending:
                finished, _ = wait(pending, return_when=FIRST_COMPLETED)
                for f in finished:
                    k = pending.pop(f)
                    try:
                        results[k] = f.result()
                    except BrokenProcessPool:
                        raise RuntimeError("a simulation worker process died; a script that simulates must start under "
                                           "`if __name__ == \"__main__\":` (workers are spawned and import it again), "
                                           "or pass workers=1") from None
                    done_frames += len(chunks[k])
                    if progress is not None:
                        progress(done_frames, len(jobs))
        except BaseException:
            pool.shutdown(wait=True, cancel_futures=True)
            raise
        pool.shutdown(wait=True)
    labels = []
    for chunk, res in zip(chunks, results):
        for job, label in zip(chunk, res):
            if writer.add_frame(job[1], job[0]) != job[2]:  # pragma: no cover - stamps are increasing per sensor
                raise RuntimeError(f"{job[1]}: frame {job[2]} out of order")
            if label is not None:
                labels.append(label)
    return labels


def _write_nav(m: Mission, writer: DatasetWriter) -> None:
    nav, dense, world = m.config.nav, m.trajectory, m.world
    rng = np.random.default_rng(salt_of(m.config.seed, "nav") & 0xFFFFFFFF)
    t = np.arange(0.0, dense.duration, 1.0 / nav.rate)
    xyz, ypr = dense.sample(t)
    depth = xyz[:, 2] + rng.normal(0, nav.depth_noise, len(t))
    writer.write_nav("depth", ["t", "depth"], zip(t, depth))
    # altitude to the real (relief) ice above the vehicle, in chunks so the rasters stay small
    surf = np.empty(len(t))
    for k in range(0, len(t), 100):
        sl = slice(k, k + 100)
        surf[sl] = world.ice_draft + world.relief_at(xyz[sl, 0], xyz[sl, 1], level=1)
    alt = xyz[:, 2] - surf + rng.normal(0, nav.altitude_noise, len(t))
    ok = (alt > 0) & (alt < nav.altitude_max)
    writer.write_nav("altitude", ["t", "altitude"], zip(t[ok], alt[ok]))
    # compass near the poles: a large bias, a slow wander and noise
    walk = np.cumsum(rng.normal(0, np.radians(nav.heading_walk_deg) * np.sqrt(1 / nav.rate), len(t)))
    walk -= np.linspace(0, walk[-1], len(t)) * 0.5
    heading = wrap_angle(ypr[:, 0] + np.radians(nav.heading_bias_deg) + walk + rng.normal(0, np.radians(nav.heading_noise_deg), len(t)))
    writer.write_nav("heading", ["t", "heading"], zip(t, heading))


def anomalies_geojson(anomalies: list[Anomaly]) -> dict:
    """Truth anomalies as GeoJSON; coordinates are local metres ``[east, north]`` (x = east as GIS
    tools expect) about the dataset origin."""
    feats = []
    for a in anomalies:
        rings = [[[round(float(p[1]), 4), round(float(p[0]), 4)] for p in np.vstack([poly, poly[:1]])] for poly in a.polygons]
        geom = {"type": "Polygon", "coordinates": [rings[0]]} if len(rings) == 1 else \
               {"type": "MultiPolygon", "coordinates": [[r] for r in rings]}
        props = {"id": a.id, "kind": a.kind, "ice_type": a.ice_type, "description": KINDS[a.kind][4],
                 "center_north": round(a.center[0], 4), "center_east": round(a.center[1], 4),
                 "radius": round(a.radius, 4)}
        if a.extra.get("colour"):
            props["colour"] = a.extra["colour"]
        feats.append({"type": "Feature", "id": a.id, "geometry": geom, "properties": props})
    return {"type": "FeatureCollection", "icenav_frame": "local metres [east, north] about the dataset origin",
            "features": feats}


def _write_truth(m: Mission, writer: DatasetWriter, order, poses, labels, sensors: list[str]) -> None:
    d = writer.truth_dir()
    stamps = np.array([o[0] for o in order])
    keep = np.concatenate([[True], np.diff(stamps) > 0])
    write_tum(d / "poses.tum", Trajectory(stamps[keep], poses[keep]))
    from ..io.files import atomic_write_text

    atomic_write_text(d / "anomalies.geojson", json.dumps(anomalies_geojson(m.world.anomalies), indent=1))
    write_csv(d / "labels.csv", ["camera", "index", "t", "ice_type", "anomaly_ids", "ice_fraction", "dropout"], labels)
    w = m.world
    write_yaml(d / "world.yaml", {
        "ice": w.ice, "seed": w.seed, "ice_draft": w.ice_draft, "relief_scale": w.relief_scale,
        "layout": {"kind": "blocks" if w.ice == "all" else "single", "block": w.layout.block,
                   "order": list(ICE_TYPES)},
        "ice_types": {k: {"reflectivity": p.reflectivity, "roughness": p.roughness,
                          "albedo_contrast": p.albedo_contrast, "transmission": p.transmission}
                      for k, p in ICE_PROPS.items()},
        "anomalies": [{"id": a.id, "kind": a.kind, "ice_type": a.ice_type,
                       "center": [round(a.center[0], 4), round(a.center[1], 4)], "radius": round(a.radius, 4)}
                      for a in w.anomalies],
    })
    write_yaml(d / "simulation.yaml", m.config.model_dump(mode="json"))
    write_yaml(d / PROVENANCE, provenance(sensors))  # what made it: simulator code, library versions, sensors rendered
