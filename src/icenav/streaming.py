"""``icenav run``: one pass over a dive, its sensor streams merged in time order, as on the vehicle.

Each sonar frame gives a sonar motion, each camera frame a camera motion and a mapped frame; every motion
is written to its odometry table and fused at once (fixed-lag smoothing by default, so poses become final
``lag`` seconds behind the newest frame); each mapped frame is georeferenced as soon as the fused pose at
its time is final.  Everything streams to ``.partial`` files, renamed when the run ends.

Every ``checkpoint_every`` seconds of mission time the run's state is written to
``checkpoint.pkl`` (atomically): the byte each streamed file had reached, the mapping's state, where
in the merged streams it was.  ``resume`` cuts the files back to those bytes, rebuilds the fusion by
replaying the odometry already on disk (iSAM2 objects do not pickle, and replay is exact: the fusion
only ever sees motions as their table rows read back), and goes on.  An interrupted and resumed run
writes the same files as an uninterrupted one.  No algorithm lives here.
"""

from __future__ import annotations

import bisect
import os
import pickle
import queue
import re
import threading
import time
from collections import Counter, deque
from concurrent.futures import Future, ThreadPoolExecutor
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable

import cv2
import numpy as np

from .config import RunConfig
from .core.errors import DatasetError, IcenavError
from .core.types import Motion, Trajectory
from .io.dataset import Dataset
from .io.files import StreamedFile, read_image, write_yaml
from .io.odometry import CAMERA_COLUMNS, SONAR_COLUMNS, as_written, camera_row, sonar_row
from .io.tables import read_csv
from .io.tum import format_tum, write_tum
from .map_run import MapRecorder
from .pipeline import (FUSION_NODE_COLUMNS, _altitude_series, _nav_series, _pick_sensor, camera_estimator, fusion_node_row,
                       odometry_trajectory, pair_rate, pick_camera, read_frame, sonar_estimator, sonar_odometry_frames,
                       unreadable_pair, write_altitude)

CHECKPOINT = "checkpoint.pkl"
ORDER = {"sonar": 0, "camera": 1}  # a sonar and a camera frame with one stamp: the sonar's first
KIND_NAME = {k: name for name, k in ORDER.items()}  # each stream kind's name
_COLUMNS = {0: SONAR_COLUMNS, 1: CAMERA_COLUMNS}  # each kind's odometry table


def merged_events(sonar_stamps, camera_stamps) -> list[tuple[float, int, int]]:
    """(t, kind, index) of every frame of both streams in time order; kind 0 sonar, 1 camera."""
    ev = [(float(t), 0, i) for i, t in enumerate(sonar_stamps)] + [(float(t), 1, i) for i, t in enumerate(camera_stamps)]
    ev.sort()
    return ev


def reason_kind(reason: str) -> str:
    """A rejection reason without its numbers, for counting: "too few tracks (12 of 80)" -> "too few tracks"."""
    return re.sub(r"\s*\([^)]*\d[^)]*\)", "", reason).strip() or reason


def run_sensors(ds: Dataset, cfg: RunConfig) -> tuple[str | None, str | None]:
    """The sonar and the camera a run uses: the configured ones, else the first sonar and the first
    up-looking camera (else the first camera)."""
    sonars = [s for s in ds.sensors.values() if s.type == "fls"]
    cams = [s for s in ds.sensors.values() if s.type == "camera"]
    sonar = _pick_sensor(ds, "fls", cfg.sonar.sensor, "forward-looking sonar").id if (sonars or cfg.sonar.sensor) else None
    camera = pick_camera(ds, cfg.camera.sensor).id if (cams or cfg.camera.sensor) else None
    if sonar is None and camera is None:
        raise DatasetError(ds.path / "dataset.yaml", "no sonar and no camera to navigate with")
    return sonar, camera


@dataclass
class FrameWork:
    """One frame's stream-local results, handed from its worker to the main loop."""

    index: int
    t: float
    image: np.ndarray | None
    why: str = ""
    motion: Motion | None = None
    row: list[str] | None = None  # the motion's table row
    features: object = None
    seconds: dict = field(default_factory=dict)


class _Failed:
    def __init__(self, exc: BaseException):
        self.exc = exc


class StreamWorker:
    """One sensor stream's per-frame work, done in order on its own thread, up to ``depth`` frames
    ahead of the main loop (OpenCV releases the GIL, so the two streams and the main loop share both
    cores).  Results come out in order; an exception in the worker is raised by ``get``.  ``cpu_s``:
    the thread's CPU time once it has ended (its own work; OpenCV's worker threads count apart)."""

    def __init__(self, indices: list[int], fn, depth: int = 8, name: str = "stream"):
        self.q: queue.Queue = queue.Queue(maxsize=depth)
        self._stop = threading.Event()
        self.cpu_s = 0.0
        self._thread = threading.Thread(target=self._run, args=(indices, fn), daemon=True, name=f"icenav-{name}")
        self._thread.start()

    def _run(self, indices, fn) -> None:
        try:
            self._work(indices, fn)
        finally:
            self.cpu_s = time.thread_time()

    def _work(self, indices, fn) -> None:
        for i in indices:
            if self._stop.is_set():
                return
            try:
                r = fn(i)
            except BaseException as e:  # noqa: BLE001 - handed to the main loop
                r = _Failed(e)
            while not self._stop.is_set():
                try:
                    self.q.put(r, timeout=0.2)
                    break
                except queue.Full:
                    continue
            if isinstance(r, _Failed):
                return

    def get(self):
        r = self.q.get()
        if isinstance(r, _Failed):
            raise r.exc
        return r

    def stop(self) -> None:
        self._stop.set()
        self._thread.join(timeout=5)


def stream_frames(sensor, indices):
    """(previous, current) frames of a stream for each of ``indices`` (consecutive), read as needed;
    previous is None for the stream's first frame."""
    prev = None
    for i in indices:
        if prev is None and i > 0:
            prev = FrameWork(i - 1, float(sensor.stamps[i - 1]), *read_frame(sensor, i - 1))
        w = FrameWork(i, float(sensor.stamps[i]), *read_frame(sensor, i))
        yield prev, w
        prev = w


class FinalPoses:
    """Fused poses that will not change any more, in time order: the mapping's georeference."""

    def __init__(self):
        self.t: list[float] = []
        self.T: list[np.ndarray] = []

    def add(self, t: float, T: np.ndarray) -> None:
        self.t.append(t)
        self.T.append(T)

    def covers(self, t: float) -> bool:
        return bool(self.t) and t <= self.t[-1]

    def at(self, t: float) -> np.ndarray | None:
        if not self.t or t < self.t[0] or t > self.t[-1]:
            return None
        j = max(1, bisect.bisect_left(self.t, t))
        return Trajectory(self.t[j - 1:j + 1], self.T[j - 1:j + 1]).at(t) if len(self.t) > 1 else self.T[0].copy()

    def trajectory(self) -> Trajectory | None:
        return Trajectory(self.t, self.T) if self.t else None


def sonar_pair_rate(ds: Dataset, cfg: RunConfig, sensor_id: str) -> float:
    """Hz at which a run pairs its sonar's frames: ``cfg.sonar.max_rate``, "auto" resolved from the
    dive (``pipeline.pair_rate``; a checkpoint from before that setting: 0, every frame, as it began)."""
    s = ds.sensors[sensor_id]
    asked = getattr(cfg.sonar, "max_rate", 0.0)
    pe = PairEstimator(ds, 0, s, cfg) if asked == "auto" else None
    frame = lambda i: FrameWork(i, float(s.stamps[i]), *read_frame(s, i))  # noqa: E731
    return pair_rate(s, asked, lambda i, j: pe.motion(frame(i), frame(j)))


def run_stream(ds: Dataset, cfg: RunConfig, kind: int, sensor_id: str, rate: float | None = None):
    """Stream ``kind`` (0 sonar, 1 camera) of a run as the run pairs its frames: the sonar's frames
    taken at most ``rate`` Hz (default: :func:`sonar_pair_rate`; ``pipeline.sonar_odometry_frames``)."""
    s = ds.sensors[sensor_id]
    if kind != 0:
        return s
    return sonar_odometry_frames(s, sonar_pair_rate(ds, cfg, sensor_id) if rate is None else rate)


def run_altitude(ds: Dataset, cfg: RunConfig, required: bool = True, progress=None):
    """The run's altitude series (``_altitude_series`` with the config's altitude and source; a
    checkpoint written before ``altitude_source`` existed resumes with ``auto``, what it ran with)."""
    return _altitude_series(ds, cfg.altitude, required=required, source=getattr(cfg, "altitude_source", "auto"),
                            progress=progress)


class PairEstimator:
    """One stream's frame-pair motion, as ``icenav run`` computes it: the estimator the config names,
    the altitude from nav (the sonar's lever arm added), an unreadable frame a rejected pair.  Shared
    by the run and by chunked odometry (``odometry_rows``), so both give the same rows."""

    def __init__(self, ds: Dataset, kind: int, sensor, cfg: RunConfig):
        self.kind, self.sensor, self.cfg = kind, sensor, cfg
        self.alt_at = run_altitude(ds, cfg)
        if kind == 0:
            self.est = sonar_estimator(sensor, cfg.sonar.method, cfg.sonar.params())
            self.lever_z = float(sensor.T_body_sensor[2, 3])  # the sonar sits this far below (+) the body origin
        else:
            self.est = camera_estimator(sensor, cfg.camera.method, cfg.camera.params())

    def motion(self, a: FrameWork, b: FrameWork) -> Motion:
        bad = unreadable_pair(self.sensor, a.t, b.t, ((a.index, a.image, a.why), (b.index, b.image, b.why)))
        if bad is not None:
            return bad
        alt = 0.5 * (self.alt_at(a.t) + self.alt_at(b.t))
        if self.kind == 0:
            return self.est.estimate(a.image, b.image, a.t, b.t, alt + self.lever_z)
        return self.est.estimate(a.image, b.image, a.t, b.t, alt if self.cfg.camera.method != "essential" else None,
                                 index=a.index)

    def warm_up(self, index: int) -> None:
        """Bring the estimator to the state it has after pair (index - 1, index) in an uninterrupted
        stream (the camera's keyframe), by estimating again the pairs that state depends on."""
        if self.kind == 0 or index < 1:
            return  # sonar pairs are independent of each other
        # pairs (r, r + 1) ... (index - 1, index), r the frame that pair's keyframe can be no older than
        for prev, cur in stream_frames(self.sensor, range(self.est.replay_from(index - 1) + 1, index + 1)):
            self.motion(prev, cur)

    def row(self, m: Motion) -> list[str]:
        """The table row, as text (what the file will hold)."""
        return [str(v) for v in (sonar_row(m) if self.kind == 0 else camera_row(m))]


def odometry_rows(dataset: str | Path, cfg: RunConfig, kind: int, sensor_id: str, first: int, last: int) -> list[list[str]]:
    """Rows of the frame pairs (i-1, i) for i in [first, last) of one stream: a chunk of a long dive's
    odometry, computed anywhere (a Dask worker), equal to the rows the one-pass run would write."""
    ds = Dataset(dataset, check_images=False)
    sensor = run_stream(ds, cfg, kind, sensor_id)
    pe = PairEstimator(ds, kind, sensor, cfg)
    pe.warm_up(first - 1)
    return [pe.row(pe.motion(prev, cur)) for prev, cur in stream_frames(sensor, range(first, last))]


class DiveRun:
    """The state of one run.  ``step()`` processes the next frame of the merged streams; ``finish()``
    writes the products.  Picklable between steps (``checkpoint``); the live objects (estimators, the
    fusion graph, the dataset) are rebuilt by ``_live`` after unpickling."""

    def __init__(self, dataset: str | Path, out: str | Path, cfg: RunConfig | None = None,
                 odometry: dict[int, list[list[str]]] | None = None):
        """``odometry``: rows already computed per stream (0 sonar, 1 camera; chunked on a cluster),
        used instead of estimating those pairs again."""
        self.cfg = cfg = cfg or RunConfig()
        self._precomputed = odometry or {}
        self.out = Path(out)
        ds = Dataset(dataset, check_images=False)
        self.ds_path = ds.path
        self.sonar_id, self.camera_id = run_sensors(ds, cfg)
        rate = sonar_pair_rate(ds, cfg, self.sonar_id) if self.sonar_id else None
        son = run_stream(ds, cfg, 0, self.sonar_id, rate) if self.sonar_id else None
        cam = ds.sensors[self.camera_id] if self.camera_id else None
        # the sonar frames its odometry pairs, of the stream's (cfg.sonar.max_rate, "auto" resolved once)
        self.sonar_frames = {"max_rate": rate, "auto": cfg.sonar.max_rate == "auto", "taken": len(son),
                             "of": len(ds.sensors[self.sonar_id])} if son else None
        self.events = merged_events(son.stamps if son else [], cam.stamps if cam else [])
        self.k = 0
        self.prev: dict[int, int | None] = {0: None, 1: None}  # index of each stream's previous frame
        self.rows = {0: 0, 1: 0}
        self.tables: dict[int, StreamedFile] = {}
        if son:
            self.tables[0] = StreamedFile(self.out / "odometry" / f"{son.id}.csv", _COLUMNS[0])
        if cam:
            self.tables[1] = StreamedFile(self.out / "odometry" / f"{cam.id}.csv", _COLUMNS[1])
        self.reasons: dict[str, Counter] = {"sonar": Counter(), "camera": Counter()}
        self.mapping = self.recorder = None
        self.pending: deque = deque()
        self.map_every = cfg.map_every_frames(cam.rate) if cam is not None else 1
        if cfg.map and cam is not None:
            from .mapping.frame import FrameMapper, MappingStream

            alt = run_altitude(ds, cfg, required=False)
            self.recorder = MapRecorder(self.out, ds, cam, cfg.mapping, "fused (streamed)", self.map_every, alt, alt is not None)
            mask = read_image(cam.static_mask, 0) if cam.static_mask is not None else None
            self.mapping = MappingStream(FrameMapper(cfg.mapping, (cam.calibration.height, cam.calibration.width), mask))
        t_first = self.events[0][0] if self.events else 0.0
        self.next_checkpoint = t_first + cfg.checkpoint_every
        self.wall = 0.0  # s of processing, over all sessions of this run
        self.stage_s: Counter = Counter()  # s per stage (workers' stages overlap the main loop's)
        write_yaml(self.out / "config.yaml", cfg.model_dump(mode="json"))
        self._live(ds, self._precomputed)
        if self.pairs:
            write_altitude(self.out, next(iter(self.pairs.values())).alt_at)
        self._write_meta("running", frames=len(self.events), map_every=self.map_every)

    def _altitude_source(self) -> str | None:
        """Where the run's altitude to the ice comes from (``Series.source``), the same for every stream."""
        return next((pe.alt_at.source for pe in self.pairs.values()), None)

    def _write_meta(self, state: str, **fields) -> None:
        """``run.yaml``: the dataset, the streams, the state, ``fields``, and every parameter each
        odometry estimator runs with (``parameters()``: defaults and automatic ones resolved)."""
        write_yaml(self.out / "run.yaml", {"dataset": str(self.ds_path), "sonar": self.sonar_id, "camera": self.camera_id,
                                           "state": state, **fields,
                                           "altitude": self._altitude_source(),
                                           "sonar_frames": getattr(self, "sonar_frames", None),
                                           "estimators": {(self.sonar_id, self.camera_id)[k]: pe.est.parameters()
                                                          for k, pe in self.pairs.items()}})

    # --- live objects ---------------------------------------------------------------------------
    _LIVE = ("ds", "son", "cam", "pairs", "fusion", "poses", "node_table", "fused_table", "cam_est",
             "last_work", "share_clahe", "extractor", "map_clahe", "workers", "_precomputed", "feature_pool",
             "prefetch")

    def _live(self, ds: Dataset | None = None, precomputed: dict | None = None) -> None:
        from .fusion import FusionStream

        cfg = self.cfg
        self._precomputed = precomputed or {}  # a resumed run estimates its pairs itself
        self.ds = ds = ds or Dataset(self.ds_path, check_images=False)
        frames = getattr(self, "sonar_frames", None) or {}  # a checkpoint from before it: every frame
        self.son = run_stream(ds, cfg, 0, self.sonar_id, frames.get("max_rate", 0.0)) if self.sonar_id else None
        self.cam = ds.sensors[self.camera_id] if self.camera_id else None
        self.pairs = {k: PairEstimator(ds, k, s, cfg) for k, s in ((0, self.son), (1, self.cam)) if s is not None}
        self.cam_est = self.pairs[1].est if 1 in self.pairs else None
        if self.cam_est is not None:
            p, m = self.cam_est.p, cfg.mapping
            self.share_clahe = ((p.clahe_clip, p.clahe_tiles, p.flatten_sigma, p.image_scale)
                                == (m.clahe_clip, m.clahe_tiles, 0.0, 1.0))
        self.poses = FinalPoses()
        self.node_table = StreamedFile(self.out / "fusion" / "nodes.csv", FUSION_NODE_COLUMNS)
        self.fused_table = StreamedFile(self.out / "trajectories" / "fused.tum")
        self.fusion = FusionStream(cfg.fusion, _nav_series(ds), on_node=self._on_node)
        self.extractor = None
        if self.mapping is not None:
            from .mapping.features import FeatureExtractor

            self.extractor = FeatureExtractor(cfg.mapping)  # the worker's own (SIFT objects are not shared)
            m = cfg.mapping
            self.map_clahe = cv2.createCLAHE(clipLimit=m.clahe_clip, tileGridSize=(m.clahe_tiles, m.clahe_tiles))
        self.last_work: dict[int, FrameWork] = {}
        for kind, i in self.prev.items():
            if i is not None:  # a resumed run: its estimators as they were after the last frame done
                sensor = self.son if kind == 0 else self.cam
                if kind not in self._precomputed:
                    self.pairs[kind].warm_up(i)
                self.last_work[kind] = FrameWork(i, float(sensor.stamps[i]), *read_frame(sensor, i))
        self.workers: dict[int, StreamWorker] = {}
        # the mapping's features on a thread of their own: the camera stream's worker is the critical
        # path (read, odometry) and the features need only the frame (not when they share its CLAHE)
        self.feature_pool = (ThreadPoolExecutor(1, thread_name_prefix="icenav-features")
                             if cfg.parallel and self.extractor is not None and not self.share_clahe else None)
        # the camera stream's frames are read and prepared for the tracker on a thread of their own,
        # ahead of its odometry (the run's critical path)
        self.prefetch: StreamWorker | None = None
        if cfg.parallel:
            for kind in self.tables:
                todo = [i for _, k, i in self.events[self.k:] if k == kind]
                if kind == 1 and todo:
                    clahe = self.cam_est.new_clahe() if 1 not in self._precomputed else None
                    self.prefetch = StreamWorker(todo, lambda i, c=clahe: self._read(1, i, c), name="camera-read")
                self.workers[kind] = StreamWorker(todo, lambda i, kind=kind: self._frame_work(kind, i), name=KIND_NAME[kind])

    def _on_node(self, node, sources) -> None:
        self.node_table.writerow(fusion_node_row(node, sources))
        self.fused_table.write(format_tum(Trajectory([node.t], [node.T])))
        self.poses.add(node.t, node.T)

    def __getstate__(self):
        for t in (self.node_table, self.fused_table):
            t.flush()
        return {k: v for k, v in self.__dict__.items() if k not in self._LIVE}

    def __setstate__(self, st):
        self.__dict__.update(st)

    # --- one frame ------------------------------------------------------------------------------
    def _frame_work(self, kind: int, i: int) -> FrameWork:
        """Everything one frame needs that depends only on its own stream: read it, and for the camera
        the CLAHE image and the mapping features (computed once for both), and the motion since the
        stream's previous frame.  Runs on the stream's worker thread, frames in order."""
        sensor = self.son if kind == 0 else self.cam
        t = float(sensor.stamps[i])
        j, img, why, gray, seconds = self.prefetch.get() if kind == 1 and self.prefetch is not None else self._read(kind, i)
        assert j == i, (j, i)
        w = FrameWork(i, t, img, why)
        w.seconds.update(seconds)
        if gray is not None:
            self.cam_est.prime(img, t, gray)
        mapped = self._mapped(kind, i)
        if mapped and img is not None:
            if self.share_clahe:  # one CLAHE image for odometry and mapping
                t1 = time.perf_counter()
                if gray is None:
                    gray = self.cam_est.prepare(img)
                    self.cam_est.prime(img, t, gray)
                w.features = self.extractor.extract(gray, self.mapping.mapper.usable)
                w.seconds["features"] = time.perf_counter() - t1
            elif self.feature_pool is not None:
                w.features = self.feature_pool.submit(self._map_features, img, w.seconds)
            else:
                w.features = self._map_features(img, w.seconds)
        prev = self.last_work.get(kind)
        if prev is not None:
            t1 = time.perf_counter()
            pre = self._precomputed.get(kind)
            # pair (i-1, i) is row i-1 of the stream's table; the motion is the row as it reads back
            w.row = pre[i - 1] if pre is not None else self.pairs[kind].row(self.pairs[kind].motion(prev, w))
            w.motion = as_written(KIND_NAME[kind], w.row)
            w.seconds["sonar odometry" if kind == 0 else "camera odometry"] = time.perf_counter() - t1
        self.last_work[kind] = FrameWork(w.index, w.t, w.image, w.why)  # what the next pair needs
        if not mapped:
            w.image = None  # the main loop needs no pixels of this frame
        return w

    def _read(self, kind: int, i: int, clahe=None) -> tuple:
        """(i, image, why, the camera tracker's prepared image or None, seconds) of frame ``i`` of a
        stream; a camera frame is prepared when given ``clahe`` (the prefetch thread's own)."""
        t0 = time.perf_counter()
        img, why = read_frame(self.son if kind == 0 else self.cam, i)
        seconds = {"read": time.perf_counter() - t0}
        gray = None
        if img is not None and clahe is not None and self.cam_est.fits(img):  # a wrong-size frame is rejected unprepared
            t1 = time.perf_counter()
            gray = self.cam_est.prepare(img, clahe)
            seconds["camera prepare"] = time.perf_counter() - t1
        return i, img, why, gray, seconds

    def _map_features(self, img: np.ndarray, seconds: dict):
        """The mapping's own CLAHE and features of a frame (the camera's preprocessing, its flattening,
        is not the mapping's)."""
        t1 = time.perf_counter()
        gray = self.map_clahe.apply(img if img.ndim == 2 else cv2.cvtColor(img, cv2.COLOR_BGR2GRAY))
        f = self.extractor.extract(gray, self.mapping.mapper.usable)
        seconds["features"] = time.perf_counter() - t1
        return f

    def _mapped(self, kind: int, i: int) -> bool:
        return kind == 1 and self.mapping is not None and i % self.map_every == 0

    def step(self) -> tuple[float, int]:
        t, kind, i = self.events[self.k]
        w = self.workers[kind].get() if self.workers else self._frame_work(kind, i)
        assert w.index == i, (kind, w.index, i)
        if isinstance(w.features, Future):
            w.features = w.features.result()
        self.stage_s.update(w.seconds)
        c0 = time.perf_counter()
        if w.motion is not None:
            m, row = w.motion, w.row
            self.tables[kind].writerow(row)
            self.rows[kind] += 1
            name = KIND_NAME[kind]
            if not m.valid:
                self.reasons[name][reason_kind(m.reason)] += 1
            self.fusion.push(name, m)
        c1 = time.perf_counter()
        self.stage_s["fusion"] += c1 - c0
        if self._mapped(kind, i):
            self.pending.extend(self.mapping.push(i, t, w.image, w.features, reason=w.why))
            self.stage_s["mapping"] += time.perf_counter() - c1
        self.prev[kind] = i
        self.k += 1
        c2 = time.perf_counter()
        self._georeference()
        self.stage_s["georeference"] += time.perf_counter() - c2
        return t, kind

    def _georeference(self, final: bool = False) -> None:
        """Mapped frames go to the recorder, in order, once the fused pose at their time is final."""
        while self.pending and (final or self.poses.covers(self.pending[0][1])):
            i, t, fm = self.pending.popleft()
            self.recorder.add(i, t, fm, self.poses.at(t))

    # --- checkpoints ----------------------------------------------------------------------------
    def checkpoint(self) -> None:
        for t in self.tables.values():
            t.flush()
        if self.recorder is not None:
            self.recorder.flush()
        tmp = self.out / (CHECKPOINT + ".tmp")
        with open(tmp, "wb") as fh:
            pickle.dump(self, fh, protocol=pickle.HIGHEST_PROTOCOL)
        os.replace(tmp, self.out / CHECKPOINT)

    @classmethod
    def resume(cls, out: str | Path, progress=None) -> "DiveRun":
        """The run at its last checkpoint, its live objects rebuilt (``progress``: for the sonar's
        altitude pass, when the run takes its altitude from the sonar)."""
        out = Path(out)
        p = out / CHECKPOINT
        if not p.is_file():
            raise DatasetError(out, "nothing to resume: no checkpoint.pkl (finished, or stopped before its first "
                                    "checkpoint: run it again without --resume)")
        try:
            with open(p, "rb") as fh:
                run = pickle.load(fh)
        except IcenavError:  # a result file the checkpoint reopens is not what it wrote
            raise
        except Exception as e:  # a checkpoint from another icenav version, or damaged
            raise DatasetError(p, f"cannot be read ({type(e).__name__}): run again without --resume") from None
        run_altitude(Dataset(run.ds_path, check_images=False), run.cfg, required=False, progress=progress)
        run._live()
        run._replay()
        return run

    def _replay(self) -> None:
        """Feed the fusion the motions already on disk, in the order the live run fed them."""
        tables = {}
        for kind, tab in self.tables.items():
            tab.flush()
            header, rows = read_csv(tab.part)
            if header != _COLUMNS[kind]:  # rows of this version would go on under the old header
                raise DatasetError(tab.part, f"its columns are another icenav version's ({len(header)}, this one "
                                             f"writes {len(_COLUMNS[kind])}): run again without --resume")
            tables[kind] = iter(rows)
        seen = {0: False, 1: False}
        for t, kind, i in self.events[:self.k]:
            if seen[kind]:
                name = KIND_NAME[kind]
                self.fusion.push(name, as_written(name, next(tables[kind])[:len(_COLUMNS[kind])]))
            seen[kind] = True

    # --- the end --------------------------------------------------------------------------------
    def _thread_cpu(self) -> dict:
        """CPU seconds of this process so far, per thread of the run (the streams' threads once they have
        ended), and of the threads OpenCV and BLAS run their work on, as the rest."""
        cpu = {"main": time.thread_time()}
        for kind, w in self.workers.items():
            cpu[KIND_NAME[kind]] = w.cpu_s
        if self.prefetch is not None:
            cpu["camera read"] = self.prefetch.cpu_s
        if self.feature_pool is not None:
            cpu["mapping features"] = self.feature_pool.submit(time.thread_time).result()
        cpu["OpenCV / BLAS threads"] = time.process_time() - sum(cpu.values())
        return {k: round(v, 2) for k, v in cpu.items()}

    def finish(self) -> dict:
        from .io.odometry import read_camera_odometry, read_sonar_odometry

        for w in [*self.workers.values(), *([self.prefetch] if self.prefetch is not None else [])]:
            w.stop()
        cpu = self._thread_cpu()
        if self.feature_pool is not None:
            self.feature_pool.shutdown()
        res = self.fusion.finish()
        self.node_table.close()
        self.fused_table.close()
        summary = {"frames": len(self.events), "fused_nodes": len(self.poses.t), "dropped": dict(res.dropped),
                   **res.adaptation_summary()}
        for kind, tab in self.tables.items():
            path = tab.close()
            sensor = self.son if kind == 0 else self.cam
            motions = (read_sonar_odometry if kind == 0 else read_camera_odometry)(path)
            _, tum, scale_known = odometry_trajectory(self.out, sensor.id, motions, float(sensor.stamps[0]))
            name = KIND_NAME[kind]
            summary[name] = {"sensor": sensor.id, "method": getattr(self.cfg, name).method, "pairs": len(motions),
                             "valid": sum(m.valid for m in motions), "table": str(path.relative_to(self.out)),
                             "trajectory": str(tum.relative_to(self.out)), "scale_known": scale_known,
                             "rejected": dict(self.reasons[name].most_common())}
            if kind == 0 and getattr(self, "sonar_frames", None):
                summary[name]["frames"] = self.sonar_frames
        if 0 in self.tables and self.cfg.fusion.loops:
            summary["loops"] = self._close_loops()
        if self.recorder is not None:
            self.pending.extend(self.mapping.finish())
            self._georeference(final=True)
            mp = self.recorder.close(self.poses.trajectory())
            summary["mapping"] = {"camera": self.camera_id, "every": self.map_every, "frames": mp["frames"], "valid": mp["valid"],
                                  "mapped_anomalies": mp["mapped_anomalies"]}
        summary["wall_s"] = round(self.wall, 2)
        summary["stage_seconds"] = {k: round(v, 2) for k, v in sorted(self.stage_s.items(), key=lambda kv: -kv[1])}
        summary["thread_cpu_s"] = cpu
        mission = self.events[-1][0] - self.events[0][0] if self.events else 0.0
        summary["mission_s"] = round(mission, 3)
        summary["real_time_factor"] = round(mission / max(self.wall, 1e-9), 2)
        summary["altitude"] = self._altitude_source()
        self._write_meta("finished", **summary)
        (self.out / CHECKPOINT).unlink(missing_ok=True)
        return summary

    def _close_loops(self) -> dict:
        """After the stream: the sonar's loop closures (``pipeline.find_sonar_loops`` with the run's sonar
        estimator) and, when there are some, the whole dive fused again in batch with them:
        ``trajectories/fused_loops.tum`` beside the streamed ``fused.tum`` (which a fixed-lag window
        could not correct once its nodes had left it)."""
        from .fusion import fuse
        from .io.odometry import read_camera_odometry, read_sonar_odometry
        from .pipeline import find_sonar_loops

        cfg = self.cfg
        found = find_sonar_loops(self.ds, self.out, self.son.id, altitude=cfg.altitude, method=cfg.sonar.method,
                                 estimator_params=cfg.sonar.params(), altitude_from=cfg.altitude_source)
        out = {"candidates": found["candidates"], "valid": found["valid"], "table": str(found["csv"].relative_to(self.out))}
        if not found["valid"]:
            return out
        son = read_sonar_odometry(self.out / "odometry" / f"{self.son.id}.csv")
        cam = read_camera_odometry(self.out / "odometry" / f"{self.cam.id}.csv") if 1 in self.tables else []
        r = fuse(son, cam, cfg.fusion.model_copy(update={"smoother": "batch"}), _nav_series(self.ds), covariances=False,
                 loops=read_sonar_odometry(found["csv"]))
        write_tum(self.out / "trajectories" / "fused_loops.tum", r.trajectory)
        cal = {"calibration": [c.as_dict() for c in r.loop_calibration]} if r.loop_calibration else {}
        return {**out, "used": r.loops, "trajectory": "trajectories/fused_loops.tum", **cal}


def run_dive(dataset: str | Path | None, out: str | Path, cfg: RunConfig | None = None, resume: bool = False,
             progress: Callable[[int, int, str], None] | None = None, odometry: dict | None = None) -> dict:
    """``icenav run``: the whole dive (or the rest of it, with ``resume``); returns the run summary.
    ``progress(done, total, status)`` after every frame; status: mission time and current position.
    A dive whose altitude comes from the sonar (no altimeter) first reads the sonar's frames for it,
    under the same progress callback."""
    if not resume and dataset is not None:  # kept for the estimators made next (one pass per process)
        run_altitude(Dataset(dataset, check_images=False), cfg or RunConfig(), required=False, progress=progress)
    run = DiveRun.resume(out, progress) if resume else DiveRun(dataset, out, cfg, odometry)
    n = len(run.events)
    t_wall = time.perf_counter()
    while run.k < n:
        t, _ = run.step()
        if t >= run.next_checkpoint:
            run.wall += time.perf_counter() - t_wall
            t_wall = time.perf_counter()
            run.checkpoint()
            run.next_checkpoint = t + run.cfg.checkpoint_every
        if progress is not None and (run.k % 10 == 0 or run.k == n):
            progress(run.k, n, _status(run, t))
    run.wall += time.perf_counter() - t_wall
    return run.finish()


def _status(run: DiveRun, t: float) -> str:
    T = run.fusion.latest()
    where = f"x {T[0, 3]:7.1f} y {T[1, 3]:7.1f} m" if T is not None else "x - y -"
    return f"t {t - run.events[0][0]:7.1f} s  {where}"
