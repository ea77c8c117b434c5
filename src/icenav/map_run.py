"""``icenav map``: the mapping loop over a dataset's camera and the files it produces.

Per frame (streamed to ``mapping/frames.csv``): texture, ice class, non-ice colour, detections per
detector, the vehicle position.  At the end: mapped anomalies (``anomalies.geojson``, local metres,
and ``anomalies.wgs84.geojson`` when the dataset has an origin), every detection as COCO JSON, the
frames of interest, thumbnails, the map figures, and scores against the truth when the dataset has it.
No algorithm lives here.
"""

from __future__ import annotations

from pathlib import Path
from typing import Callable

import numpy as np

from .core.errors import DatasetError
from .core.types import Trajectory
from .io.dataset import Dataset, frame_name
from .io.files import StreamedFile, read_image, write_yaml
from .pipeline import _altitude_series, pick_camera, read_frame

FRAME_COLUMNS = ["index", "t", "valid", "reason", "texture_pct", "ice_class", "relief_sigma", "relief_ice", "non_blue_pct", "features",
                 "features_det", "local_max_det", "blue_threshold_det", "fused_det", "fused_evidence", "x", "y"]
DET_COLUMN = {"features": "features_det", "local-max": "local_max_det", "blue-threshold": "blue_threshold_det",
              "fused": "fused_det"}


def resolve_trajectory(run: Path, ds: Dataset, name: str) -> tuple[Trajectory | None, str]:
    """``auto`` (fused, else truth, else none), ``none``, ``truth``, a trajectory name in the run
    (``fused``, ``fls``, ``cam_up``...) or a path to a TUM file."""
    from .io.tum import read_tum

    if name == "none":
        return None, "none"
    if name == "auto":
        if (run / "trajectories" / "fused.tum").is_file():
            return read_tum(run / "trajectories" / "fused.tum"), "fused"
        if ds.has_truth:
            return ds.truth_poses(), "truth"
        return None, "none"
    if name == "truth":
        if not ds.has_truth:
            raise DatasetError(ds.path / "truth" / "poses.tum", "no truth trajectory in this dataset")
        return ds.truth_poses(), "truth"
    p = Path(name)
    if p.suffix == ".tum" and p.is_file():
        return read_tum(p), str(p)
    for cand in (run / "trajectories" / f"{name}.tum", run / "trajectories" / f"{name}.unscaled.tum"):
        if cand.is_file():
            if cand.name.endswith(".unscaled.tum"):
                raise DatasetError(cand, "has no metric scale; mapping needs metres")
            return read_tum(cand), name
    have = sorted(q.stem for q in (run / "trajectories").glob("*.tum")) if (run / "trajectories").is_dir() else []
    raise DatasetError(run / "trajectories", f"no trajectory {name!r} (have: {', '.join(have) or 'none'}; or truth, none, a .tum path)")


class MapRecorder:
    """The files of one camera's mapping, frame by frame: ``add(index, t, frame_map, T_world_body)``
    streams a row to ``mapping/frames.csv.partial`` and feeds the georeferencing, the COCO list and the
    scorer; ``close(trajectory)`` writes the products.  Picklable between frames (the run's checkpoint):
    its frame table reopens at the byte it had reached, so a resumed run continues the same file."""

    def __init__(self, out: Path, ds: Dataset, sensor, cfg, traj_name: str, every: int, alt_at, georef: bool):
        from .evaluation.mapping import MappingScorer
        from .mapping.frame import DETECTORS
        from .mapping.georef import AnomalyMerger

        self.out, self.ds_path, self.sensor_id, self.cfg, self.traj_name = Path(out), ds.path, sensor.id, cfg, traj_name
        self.K, self.T_bc, self.alt_at, self.georef = sensor.calibration, sensor.T_body_sensor, alt_at, georef
        self.mdir = self.out / "mapping"
        (self.mdir / "thumbnails").mkdir(parents=True, exist_ok=True)
        self.warnings: list[str] = []
        if traj_name != "none" and alt_at is None:
            self.warnings.append("no altitude (nav/altitude.csv or --altitude): detections are not georeferenced")
        write_yaml(self.mdir / "config.yaml", {"mapping": cfg.model_dump(), "dataset": str(ds.path), "camera": sensor.id,
                                               "trajectory": traj_name, "every": every})
        self.scorer = self.projector = None
        self.labels: dict = {}
        if ds.has_truth and ds.truth_anomalies() is not None and ds.truth_world() is not None:
            self.projector = self._projector(ds, sensor)
            self.scorer = MappingScorer(self.projector.anoms, DETECTORS)
            tl = ds.truth_labels()
            self.labels = {int(r[1]): r[3] for r in tl[1] if r[0] == sensor.id} if tl else {}
            self.truth_poses = ds.truth_poses()
            self.truth_along = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(self.truth_poses.positions[:, :2], axis=0), axis=1))])
        window = max(50, int(2 * cfg.relief_window * max(sensor.rate, 1) / every))
        self.mergers = {d: AnomalyMerger(cfg.merge_distance, window=window, max_radius=cfg.max_anomaly_radius)
                        for d in DETECTORS}
        self.mapped: dict[str, list] = {d: [] for d in DETECTORS}
        self.coco_images: list = []
        self.coco_anns: list = []
        self.per_frame: list[tuple] = []  # (index, t, texture, non_blue, detections per detector, x, y) for the figures
        self.counts = {"frames": 0, "valid": 0, "skipped": {}}
        self._grey_warned = False
        self.table = StreamedFile(self.mdir / "frames.csv", FRAME_COLUMNS)

    @staticmethod
    def _projector(ds: Dataset, sensor):
        """The truth anomalies as seen by this camera, on the simulated ice's relief."""
        from .evaluation.mapping_truth import TruthProjector, simulated_ice_weights, simulated_relief, truth_anomalies

        mask = read_image(sensor.static_mask, 0) if sensor.static_mask is not None else None
        truth = ds.path / "truth"
        return TruthProjector(truth_anomalies(ds.truth_anomalies()), sensor.calibration, float(ds.truth_world()["ice_draft"]),
                              None if mask is None else (mask == 0).astype(np.uint8), relief=simulated_relief(truth),
                              ice_weights=simulated_ice_weights(truth))

    def __getstate__(self):  # the projector holds the rebuilt simulated world: remade, not pickled
        st = self.__dict__.copy()
        st["projector"] = None
        return st

    def __setstate__(self, st):
        self.__dict__.update(st)
        if self.scorer is not None:
            ds = Dataset(self.ds_path, check_images=False)
            self.projector = self._projector(ds, pick_camera(ds, self.sensor_id))

    def flush(self) -> None:
        self.table.flush()

    # --- frames --------------------------------------------------------------------------------
    def add(self, i: int, t: float, fm, T_wb: np.ndarray | None) -> None:
        from .mapping.frame import DETECTORS
        from .mapping.georef import pixels_to_ice

        w, K = self.table, self.K
        self.counts["frames"] += 1
        x = y = float("nan")
        if T_wb is not None:
            x, y = float(T_wb[0, 3]), float(T_wb[1, 3])
        if not fm.valid:
            self.counts["skipped"][fm.reason] = self.counts["skipped"].get(fm.reason, 0) + 1
            w.writerow([i, f"{t:.9f}", 0, fm.reason, *[""] * (len(FRAME_COLUMNS) - 6), f"{x:.4f}", f"{y:.4f}"])
            return
        self.counts["valid"] += 1
        if "local-max" not in fm.detections and not self._grey_warned:
            self.warnings.append("grayscale camera: the hue detectors (local-max, blue-threshold) and the colour cue are off")
            self._grey_warned = True
        n = {d: len(fm.detections.get(d, [])) for d in DETECTORS}
        ev = sorted({e for d in fm.detections["fused"] for e in d.evidence})
        w.writerow([i, f"{t:.9f}", 1, "", f"{fm.texture:.4f}", fm.ice_class,
                    "" if not np.isfinite(fm.relief_sigma) else f"{fm.relief_sigma:.5f}", int(fm.relief_ice),
                    "" if not np.isfinite(fm.non_blue) else f"{fm.non_blue:.5f}", fm.n_features,
                    *["" if d not in fm.detections else n[d] for d in DETECTORS], ";".join(ev), f"{x:.4f}", f"{y:.4f}"])
        self.per_frame.append((i, t, fm.texture, fm.non_blue, n, x, y))
        self.coco_images.append({"id": i + 1, "file_name": f"{self.sensor_id}/{frame_name(i)}", "width": K.width,
                                 "height": K.height, "t": round(t, 9)})
        for d, dets in fm.detections.items():
            for det in dets:
                seg = [round(float(v), 1) for v in det.outline.ravel()] if len(det.outline) >= 3 else []
                self.coco_anns.append({"image_id": i + 1, "category": d, "bbox": det.bbox, "area": det.area,
                                       "segmentation": seg, "score": det.score,
                                       "attributes": {"evidence": list(det.evidence)}})
        if self.georef and T_wb is not None:
            T_wc = T_wb @ self.T_bc
            z_ice = T_wb[2, 3] - self.alt_at(t)
            for d, dets in fm.detections.items():
                for det in dets:
                    P = pixels_to_ice(K, T_wc, np.vstack([det.centroid, det.outline]), z_ice)
                    ok = np.isfinite(P[:, 0])
                    if not ok[0]:
                        continue
                    self.mergers[d].add(i, t, P[0, :2], P[1:][ok[1:], :2], det.area, det.bbox, set(det.evidence))
        if self.scorer is not None:
            Tt = self.truth_poses.at(t)
            views = self.projector.views(Tt @ self.T_bc) if Tt is not None else {}
            mix = self.projector.ice_mix(Tt @ self.T_bc) if Tt is not None else None
            along = float(np.interp(t, self.truth_poses.stamps, self.truth_along))
            self.scorer.add(self.labels.get(i, ""), fm.texture, fm.ice_class, fm.detections, views, along, mix)
        for d in DETECTORS:
            self.mapped[d] += self.mergers[d].pop_final(i)

    def close(self, traj: Trajectory | None) -> dict:
        """Rename the frame table and write the products; ``traj`` is the trajectory the positions came from."""
        from .map_products import write_products
        from .mapping.frame import DETECTORS

        self.table.close()
        for d in DETECTORS:
            self.mapped[d] += self.mergers[d].finish()
            self.mapped[d] = [a for a in self.mapped[d] if len(a.frames) >= self.cfg.min_frames]
        ds = Dataset(self.ds_path, check_images=False)
        s = pick_camera(ds, self.sensor_id)
        return write_products(self.out, ds, s, self.cfg, self.mapped, self.coco_images, self.coco_anns, self.per_frame,
                              traj, self.traj_name, self.scorer, self.warnings, self.counts, self.labels)


def run_mapping(dataset: str | Path, out: str | Path, trajectory: str = "auto", cfg=None, camera: str | None = None,
                altitude: float | None = None, every: int = 1,
                progress: Callable[[int, int], None] | None = None) -> dict:
    from .config import MappingConfig
    from .mapping.frame import FrameMapper, MappingStream

    cfg = cfg or MappingConfig()
    # frames are checked one by one as they are read: a bad one is a skipped row, not a failed run
    ds = dataset if isinstance(dataset, Dataset) else Dataset(dataset, check_images=False)
    s = pick_camera(ds, camera)
    out = Path(out)
    traj, traj_name = resolve_trajectory(out, ds, trajectory)
    alt_at = _altitude_series(ds, altitude, required=False)
    rec = MapRecorder(out, ds, s, cfg, traj_name, every, alt_at, georef=traj is not None and alt_at is not None)
    mask = read_image(s.static_mask, 0) if s.static_mask is not None else None
    stream = MappingStream(FrameMapper(cfg, (s.calibration.height, s.calibration.width), mask))

    def handle(done):
        for i, t, fm in done:
            rec.add(i, t, fm, traj.at(t) if traj is not None else None)

    idx = list(range(0, len(s), max(1, every)))
    for k, i in enumerate(idx):
        img, why = read_frame(s, i)
        handle(stream.push(i, float(s.stamps[i]), img, reason=why))
        if k % 200 == 0:
            rec.flush()
        if progress:
            progress(k + 1, len(idx))
    handle(stream.finish())
    return rec.close(traj)
