"""``icenav map``: the mapping loop over a dataset's camera and the files it produces.

Per frame (streamed to ``mapping/frames.csv``): texture, ice class, non-ice colour, detections per
detector, the vehicle position.  At the end: mapped anomalies (``anomalies.geojson``, local metres,
and ``anomalies.wgs84.geojson`` when the dataset has an origin), every detection as COCO JSON, the
frames of interest, thumbnails, the map figures, and scores against the truth when the dataset has it.
No algorithm lives here.
"""

from __future__ import annotations

import csv
import os
from pathlib import Path
from typing import Callable

import numpy as np

from .core.errors import DatasetError, FileFormatError
from .core.types import Trajectory
from .io.dataset import Dataset
from .io.files import read_image, write_yaml
from .pipeline import _altitude_series, _pick_sensor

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


def run_mapping(dataset: str | Path, out: str | Path, trajectory: str = "auto", cfg=None, camera: str | None = None,
                altitude: float | None = None, every: int = 1,
                progress: Callable[[int, int], None] | None = None) -> dict:
    from .config import MappingConfig
    from .evaluation.mapping import MappingScorer
    from .evaluation.mapping_truth import TruthProjector, simulated_relief, truth_anomalies
    from .mapping.frame import DETECTORS, FrameMapper, MappingStream, is_grayscale
    from .mapping.georef import AnomalyMerger, pixels_to_ice

    cfg = cfg or MappingConfig()
    # frames are checked one by one as they are read: a bad one is a skipped row, not a failed run
    ds = dataset if isinstance(dataset, Dataset) else Dataset(dataset, check_images=False)
    s = _pick_sensor(ds, "camera", camera, "camera")
    K, T_bc = s.calibration, s.T_body_sensor
    out = Path(out)
    mdir = out / "mapping"
    (mdir / "thumbnails").mkdir(parents=True, exist_ok=True)
    traj, traj_name = resolve_trajectory(out, ds, trajectory)
    alt_at = _altitude_series(ds, altitude, required=False)
    warnings: list[str] = []
    if traj is not None and alt_at is None:
        warnings.append("no altitude (nav/altitude.csv or --altitude): detections are not georeferenced")
    georef = traj is not None and alt_at is not None
    mask = read_image(s.static_mask, 0) if s.static_mask is not None else None
    mapper = FrameMapper(cfg, (K.height, K.width), mask)
    stream = MappingStream(mapper)
    write_yaml(mdir / "config.yaml", {"mapping": cfg.model_dump(), "dataset": str(ds.path), "camera": s.id,
                                      "trajectory": traj_name, "every": every})

    # truth, for the scores
    scorer = projector = labels = None
    if ds.has_truth and ds.truth_anomalies() is not None and ds.truth_world() is not None:
        truths = truth_anomalies(ds.truth_anomalies())
        projector = TruthProjector(truths, K, float(ds.truth_world()["ice_draft"]),
                                   None if mask is None else (mask == 0).astype(np.uint8),
                                   relief=simulated_relief(ds.path / "truth"))
        scorer = MappingScorer(truths, DETECTORS)
        tl = ds.truth_labels()
        labels = {int(r[1]): r[3] for r in tl[1] if r[0] == s.id} if tl else {}
        truth_poses = ds.truth_poses()
        truth_along = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(truth_poses.positions[:, :2], axis=0), axis=1))])

    mergers = {d: AnomalyMerger(cfg.merge_distance, window=max(50, int(2 * cfg.relief_window * max(s.rate, 1) / every)),
                                max_radius=cfg.max_anomaly_radius)
               for d in DETECTORS}
    mapped: dict[str, list] = {d: [] for d in DETECTORS}
    coco_images, coco_anns = [], []
    per_frame: list[tuple] = []  # (index, t, texture, non_blue, detections per detector, x, y) for the figures
    final = mdir / "frames.csv"
    part = final.with_name(final.name + ".partial")
    counts = {"frames": 0, "valid": 0, "skipped": {}}
    grey_warned = False

    def handle(done, w):
        nonlocal grey_warned
        for i, t, fm in done:
            counts["frames"] += 1
            T_wb = traj.at(t) if traj is not None else None
            x = y = float("nan")
            if T_wb is not None:
                x, y = float(T_wb[0, 3]), float(T_wb[1, 3])
            if not fm.valid:
                counts["skipped"][fm.reason] = counts["skipped"].get(fm.reason, 0) + 1
                w.writerow([i, f"{t:.9f}", 0, fm.reason, *[""] * (len(FRAME_COLUMNS) - 6), f"{x:.4f}", f"{y:.4f}"])
                continue
            counts["valid"] += 1
            if "local-max" not in fm.detections and not grey_warned:
                warnings.append("grayscale camera: the hue detectors (local-max, blue-threshold) and the colour cue are off")
                grey_warned = True
            n = {d: len(fm.detections.get(d, [])) for d in DETECTORS}
            ev = sorted({e for d in fm.detections["fused"] for e in d.evidence})
            w.writerow([i, f"{t:.9f}", 1, "", f"{fm.texture:.4f}", fm.ice_class,
                        "" if not np.isfinite(fm.relief_sigma) else f"{fm.relief_sigma:.5f}", int(fm.relief_ice),
                        "" if not np.isfinite(fm.non_blue) else f"{fm.non_blue:.5f}", fm.n_features,
                        *["" if d not in fm.detections else n[d] for d in DETECTORS], ";".join(ev), f"{x:.4f}", f"{y:.4f}"])
            per_frame.append((i, t, fm.texture, fm.non_blue, n, x, y))
            coco_images.append({"id": i + 1, "file_name": f"{s.id}/{i:06d}.png", "width": K.width, "height": K.height,
                                "t": round(t, 9)})
            for d, dets in fm.detections.items():
                for det in dets:
                    seg = [round(float(v), 1) for v in det.outline.ravel()] if len(det.outline) >= 3 else []
                    coco_anns.append({"image_id": i + 1, "category": d, "bbox": det.bbox, "area": det.area,
                                      "segmentation": seg, "score": det.score,
                                      "attributes": {"evidence": list(det.evidence)}})
            if georef and T_wb is not None:
                T_wc = T_wb @ T_bc
                z_ice = T_wb[2, 3] - alt_at(t)
                for d, dets in fm.detections.items():
                    for det in dets:
                        P = pixels_to_ice(K, T_wc, np.vstack([det.centroid, det.outline]), z_ice)
                        ok = np.isfinite(P[:, 0])
                        if not ok[0]:
                            continue
                        mergers[d].add(i, t, P[0, :2], P[1:][ok[1:], :2], det.area, det.bbox, set(det.evidence))
            if scorer is not None:
                Tt = truth_poses.at(t)
                views = projector.views(Tt @ T_bc) if Tt is not None else {}
                along = float(np.interp(t, truth_poses.stamps, truth_along))
                scorer.add(labels.get(i, ""), fm.texture, fm.ice_class, fm.detections, views, along)
            for d in DETECTORS:
                mapped[d] += mergers[d].pop_final(i)

    idx = list(range(0, len(s), max(1, every)))
    with open(part, "w", newline="") as fh:
        w = csv.writer(fh, lineterminator="\n")
        w.writerow(FRAME_COLUMNS)
        for k, i in enumerate(idx):
            t = float(s.stamps[i])
            try:
                img = s.read(i)
                why = ""
            except FileFormatError as e:
                img, why = None, e.problem
            handle(stream.push(i, t, img, reason=why), w)
            if k % 200 == 0:
                fh.flush()
            if progress:
                progress(k + 1, len(idx))
        handle(stream.finish(), w)
    os.replace(part, final)
    for d in DETECTORS:
        mapped[d] += mergers[d].finish()
        mapped[d] = [a for a in mapped[d] if len(a.frames) >= cfg.min_frames]

    from .map_products import write_products

    summary = write_products(out, ds, s, cfg, mapped, coco_images, coco_anns, per_frame, traj, traj_name,
                             scorer, warnings, counts, labels or {})
    return summary
